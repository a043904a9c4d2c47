import numpy as np
import pytest
import torch
import torch.nn.functional as F
import torchvision

from taksie_learning import representation as rep
from taksie_learning.checkpoint import CheckpointError
from taksie_learning.representation import EncoderConfig


def _frames(n: int, size: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (n, size, size, 3), dtype=np.uint8)


def _randomise_bn(module: torch.nn.Module) -> None:
    """Non-default BatchNorm statistics, so that a loader that drops buffers is caught."""
    gen = torch.Generator().manual_seed(5)
    for m in module.modules():
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.copy_(torch.randn(m.running_mean.shape, generator=gen) * 0.1)
            m.running_var.copy_(torch.rand(m.running_var.shape, generator=gen) + 0.5)


def _reference(model: torch.nn.Module, frames: np.ndarray, mean, std) -> np.ndarray:
    """The published preprocessing on frames already at 224 px: [0, 255] / 255, mean/std."""
    x = torch.from_numpy(frames).permute(0, 3, 1, 2).float() / 255.0
    x = (x - torch.tensor(mean).view(1, 3, 1, 1)) / torch.tensor(std).view(1, 3, 1, 1)
    with torch.no_grad():
        return model.eval()(x).numpy()


@pytest.mark.parametrize('kwargs, field', [
    ({'kind': 'vit'}, 'kind'),
    ({'kind': 'liv', 'input_size': 96}, 'input_size'),
    ({'kind': 'r3m', 'arch': 'resnet101'}, 'arch'),
    ({'kind': 'r3m', 'dim': 128}, 'dim'),
    ({'kind': 'tcn', 'width': 12}, 'width'),
    ({'kind': 'tcn', 'input_size': 16}, 'input_size'),
    ({'kind': 'tcn', 'weights': 'x.pt'}, 'weights'),
])
def test_config_rejects_bad_values_naming_the_field(kwargs, field):
    with pytest.raises(ValueError, match=f'^{field}:'):
        EncoderConfig(**kwargs)


def test_config_resolves_kind_defaults():
    assert (EncoderConfig(kind='tcn').input_size, EncoderConfig(kind='tcn').dim) == (64, 128)
    assert EncoderConfig(kind='r3m', arch='resnet50').dim == 2048
    assert EncoderConfig(kind='r3m', arch='resnet34').dim == 512
    assert (EncoderConfig(kind='liv').input_size, EncoderConfig(kind='liv').dim) == (224, 1024)
    assert EncoderConfig(kind='pixels').dim == 3 * 32 * 32


def test_tcn_embed_is_batched_fp32_and_deterministic():
    enc = rep.build_encoder(EncoderConfig(kind='tcn', input_size=32, width=8, dim=16), random_init=True)
    frames = _frames(5, 48)
    out = enc.embed(frames)
    assert out.shape == (5, 16) and out.dtype == np.float32
    enc.batch_size = 2
    np.testing.assert_allclose(enc.embed(frames), out, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(enc.embed(frames[3:4])[0], out[3], rtol=1e-5, atol=1e-6)
    assert not np.allclose(out[0], out[1])
    with pytest.raises(ValueError, match='frames'):
        enc.embed(frames[0])
    with pytest.raises(ValueError, match='uint8'):
        enc.embed(frames.astype(np.float32))


def test_random_encoders_need_to_be_asked_for():
    with pytest.raises(ValueError, match='^weights:'):
        rep.build_encoder(EncoderConfig(kind='r3m'))
    with pytest.raises(ValueError, match='^weights:'):
        rep.build_encoder(EncoderConfig(kind='tcn'))


def test_pixels_baseline_standardises_each_frame():
    enc = rep.build_encoder(EncoderConfig(kind='pixels', input_size=8))
    frames = _frames(3, 40)
    out = enc.embed(frames)
    assert out.shape == (3, 192)
    np.testing.assert_allclose(out.mean(1), 0.0, atol=1e-5)
    np.testing.assert_allclose(out.std(1), 1.0, atol=1e-3)
    # a uniform brightness change leaves the standardised pixels (almost) unchanged
    darker = (frames // 2).astype(np.uint8)
    assert enc.similarity(enc.embed(darker), out).min() > 0.99


def test_frames_to_input_resizes_shorter_side_and_centre_crops():
    frames = np.zeros((1, 40, 80, 3), np.uint8)
    frames[:, :, 20:60] = 255          # the centre square is white, the sides black
    x = rep.frames_to_input(frames, 20)
    assert x.shape == (1, 3, 20, 20) and x.is_contiguous()
    assert float(x[..., 1:-1].min()) > 0.99   # (the antialiasing filter blends the outer columns)
    assert float(x.mean()) > 0.98


def test_similarity_is_cosine():
    a = np.array([[1.0, 0.0], [1.0, 1.0]])
    b = np.array([[3.0, 0.0], [-1.0, 1.0]])
    np.testing.assert_allclose(rep.cosine_similarity(a, b), [1.0, 0.0], atol=1e-12)
    assert rep.cosine_similarity(np.array([1.0, 2.0]), np.array([-2.0, -4.0])) == pytest.approx(-1.0)


def test_tcn_checkpoint_round_trip_is_bit_exact(tmp_path):
    enc = rep.build_encoder(EncoderConfig(kind='tcn', input_size=32, width=8, dim=16), random_init=True)
    rep.save_encoder(tmp_path, enc)
    loaded = rep.load_encoder(tmp_path)
    assert loaded.config == enc.config
    for key, value in enc.net.state_dict().items():
        assert torch.equal(value, loaded.net.state_dict()[key])
    frames = _frames(3, 32)
    assert np.array_equal(loaded.embed(frames), enc.embed(frames))


def _r3m_file(tmp_path, arch='resnet18', mutate=None):
    torch.manual_seed(11)
    source = torchvision.models.get_model(arch, weights=None)
    source.fc = torch.nn.Identity()
    _randomise_bn(source)
    state = {f'module.convnet.{k}': v for k, v in source.state_dict().items()}
    state['module.lang_enc.model.embeddings.weight'] = torch.randn(4, 3)  # ignored
    state['module.lang_rew.0.weight'] = torch.randn(2, 2)                # ignored
    if mutate:
        mutate(state)
    path = tmp_path / 'r3m_model.pt'
    torch.save({'r3m': state, 'step': 7}, path)
    return source, path


def test_r3m_checkpoint_loads_key_for_key(tmp_path):
    source, path = _r3m_file(tmp_path)
    enc = rep.build_encoder(EncoderConfig(kind='r3m', arch='resnet18', weights=str(path)))
    assert enc.dim == 512
    frames = _frames(2, 224)
    np.testing.assert_allclose(enc.embed(frames), _reference(source, frames, rep.IMAGENET_MEAN,
                                                             rep.IMAGENET_STD), rtol=1e-4, atol=1e-5)
    assert enc.embed(_frames(1, 200)).shape == (1, 512)
    # saved in the project's own format, it loads back bit-exact
    rep.save_encoder(tmp_path / 'ours', enc)
    again = rep.load_encoder(tmp_path / 'ours')
    assert again.config.weights is None
    assert np.array_equal(again.embed(frames), enc.embed(frames))


def test_r3m_resnet50_is_2048_d():
    net = rep.build_net(EncoderConfig(kind='r3m', arch='resnet50', input_size=64))
    with torch.no_grad():
        assert net.eval()(torch.rand(1, 3, 64, 64)).shape == (1, 2048)


@pytest.mark.parametrize('mutate, message', [
    (lambda s: s.pop('module.convnet.layer1.0.conv1.weight'),
     r"missing key 'module\.convnet\.layer1\.0\.conv1\.weight'"),
    (lambda s: s.pop('module.convnet.bn1.running_var'), r"missing key 'module\.convnet\.bn1\.running_var'"),
    (lambda s: s.update({'module.convnet.conv1.weight': torch.zeros(64, 3, 3, 3)}),
     r"key 'module\.convnet\.conv1\.weight' has shape \(64, 3, 3, 3\)"),
    (lambda s: s.update({'module.convnet.fc.weight': torch.zeros(10, 512)}),
     r"unexpected key 'module\.convnet\.fc\.weight'"),
])
def test_r3m_checkpoint_errors_name_file_and_key(tmp_path, mutate, message):
    _, path = _r3m_file(tmp_path, mutate=mutate)
    with pytest.raises(CheckpointError, match=message) as err:
        rep.build_encoder(EncoderConfig(kind='r3m', weights=str(path)))
    assert str(path) in str(err.value)


class NotATensor:
    pass


def test_published_files_are_never_unpickled(tmp_path):
    path = tmp_path / 'evil.pt'
    torch.save({'r3m': NotATensor()}, path)
    with pytest.raises(CheckpointError, match='evil.pt: not a tensors-only'):
        rep.build_encoder(EncoderConfig(kind='r3m', weights=str(path)))
    torch.save({'liv': {}}, path)
    with pytest.raises(CheckpointError, match=r"evil\.pt: no 'r3m' entry \(found \['liv'\]\)"):
        rep.build_encoder(EncoderConfig(kind='r3m', weights=str(path)))
    torch.save({'r3m': {'convnet.conv1.weight': torch.zeros(1)}}, path)
    with pytest.raises(CheckpointError, match="no keys start with 'module.convnet.'"):
        rep.build_encoder(EncoderConfig(kind='r3m', weights=str(path)))
    with pytest.raises(CheckpointError, match='missing.pt: no such file'):
        rep.build_encoder(EncoderConfig(kind='r3m', weights=str(tmp_path / 'missing.pt')))


def test_clip_rn50_has_openai_names_and_shapes():
    state = rep.CLIPModifiedResNet().state_dict()
    expected = {
        'conv1.weight': (32, 3, 3, 3), 'conv3.weight': (64, 32, 3, 3),
        'layer1.0.downsample.0.weight': (256, 64, 1, 1), 'layer1.0.downsample.1.running_var': (256,),
        'layer2.0.conv3.weight': (512, 128, 1, 1), 'layer3.5.bn3.weight': (1024,),
        'layer4.0.downsample.0.weight': (2048, 1024, 1, 1), 'layer4.2.conv2.weight': (512, 512, 3, 3),
        'attnpool.positional_embedding': (50, 2048), 'attnpool.q_proj.weight': (2048, 2048),
        'attnpool.c_proj.weight': (1024, 2048), 'attnpool.c_proj.bias': (1024,),
    }
    for key, shape in expected.items():
        assert tuple(state[key].shape) == shape, key
    assert 'layer1.1.downsample.0.weight' not in state and 'layer4.3.conv1.weight' not in state


def test_clip_attention_pool_matches_torch_multi_head_attention():
    torch.manual_seed(0)
    pool = rep.CLIPAttentionPool(spatial=3, embed_dim=32, heads=4, output_dim=8).eval()
    x = torch.randn(2, 32, 3, 3)
    tokens = x.flatten(2).permute(2, 0, 1)                       # (L, B, C)
    tokens = torch.cat([tokens.mean(0, keepdim=True), tokens]) + pool.positional_embedding[:, None]
    ref, _ = F.multi_head_attention_forward(
        query=tokens[:1], key=tokens, value=tokens, embed_dim_to_check=32, num_heads=4,
        q_proj_weight=pool.q_proj.weight, k_proj_weight=pool.k_proj.weight,
        v_proj_weight=pool.v_proj.weight, in_proj_weight=None,
        in_proj_bias=torch.cat([pool.q_proj.bias, pool.k_proj.bias, pool.v_proj.bias]),
        bias_k=None, bias_v=None, add_zero_attn=False, dropout_p=0.0,
        out_proj_weight=pool.c_proj.weight, out_proj_bias=pool.c_proj.bias,
        use_separate_proj_weight=True, training=False, need_weights=False)
    with torch.no_grad():
        torch.testing.assert_close(pool(x), ref[0])


def test_liv_checkpoint_loads_visual_keys_and_ignores_the_text_tower(tmp_path):
    torch.manual_seed(3)
    source = rep.CLIPModifiedResNet()
    _randomise_bn(source)
    state = {f'module.model.visual.{k}': v for k, v in source.state_dict().items()}
    state.update({  # CLIP's text tower and LIV's other entries: all to be ignored
        'module.model.positional_embedding': torch.randn(77, 512),
        'module.model.token_embedding.weight': torch.randn(16, 512),
        'module.model.transformer.resblocks.0.attn.in_proj_weight': torch.randn(1536, 512),
        'module.model.ln_final.weight': torch.randn(512),
        'module.model.text_projection': torch.randn(512, 1024),
        'module.model.logit_scale': torch.tensor(4.6),
    })
    path = tmp_path / 'liv_snapshot.pt'
    torch.save({'liv': state}, path)
    enc = rep.build_encoder(EncoderConfig(kind='liv', weights=str(path)))
    frames = _frames(2, 224)
    out = enc.embed(frames)
    assert out.shape == (2, 1024)
    np.testing.assert_allclose(out, _reference(source, frames, rep.CLIP_MEAN, rep.CLIP_STD),
                               rtol=1e-4, atol=1e-4)

    del state['module.model.visual.attnpool.k_proj.bias']
    torch.save({'liv': state}, path)
    message = r"liv_snapshot\.pt.*missing key 'module\.model\.visual\.attnpool\.k_proj\.bias'"
    with pytest.raises(CheckpointError, match=message):
        rep.build_encoder(EncoderConfig(kind='liv', weights=str(path)))
