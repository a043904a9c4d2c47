"""Text encoders: the packaged MiniLM and a tiny CLIP text tower saved to disk."""
import json

import pytest
import torch

from taksie_learning.text import CLIPText, MiniLMText

LEFT, RIGHT = 'push the red block to the left', 'push the red block to the right'


@pytest.fixture(scope='module')
def minilm():
    return MiniLMText(max_length=16)


def test_minilm_shapes_mask_and_cache(minilm):
    tokens, mask = minilm.encode([LEFT, '', LEFT])
    assert tokens.shape == (3, 16, 384) and tokens.dtype == torch.float32
    assert mask.shape == (3, 16) and mask.dtype == torch.bool
    assert int(mask[0].sum()) > int(mask[1].sum()) >= 2  # [CLS] ... [SEP] vs [CLS] [SEP]
    assert torch.equal(tokens[0], tokens[2])
    assert not any(p.requires_grad for p in minilm.model.parameters())
    again, _ = minilm.encode([LEFT])
    assert torch.equal(again[0], tokens[0])
    with pytest.raises(TypeError):
        minilm.encode(LEFT)


def test_minilm_tokens_separate_left_from_right_better_than_pooled(minilm):
    pooled = minilm.pooled([LEFT, RIGHT])
    pooled_cos = float(pooled[0] @ pooled[1])
    assert pooled_cos > 0.95  # measured about 0.98: the sentence vectors barely differ
    tokens, mask = minilm.encode([LEFT, RIGHT])
    assert torch.equal(mask[0], mask[1])
    per_token = torch.nn.functional.cosine_similarity(tokens[0], tokens[1], dim=-1)[mask[0]]
    assert float(per_token.min()) < pooled_cos - 0.05  # the direction token stands out (about 0.88)


def write_tiny_clip_tokenizer(directory):
    letters = [chr(c) for c in range(ord('a'), ord('z') + 1)]
    vocab = {tok: i for i, tok in enumerate(letters + [c + '</w>' for c in letters]
                                            + ['<|startoftext|>', '<|endoftext|>'])}
    (directory / 'vocab.json').write_text(json.dumps(vocab))
    (directory / 'merges.txt').write_text('#version: 0.2\n')
    return len(vocab)


@pytest.mark.parametrize('layout', ['transformers', 'diffusers'])
def test_clip_text_from_a_local_directory(tmp_path, layout):
    from transformers import CLIPTextConfig, CLIPTextModel, CLIPTokenizer

    model_dir = tmp_path / ('text_encoder' if layout == 'diffusers' else 'clip')
    tok_dir = tmp_path / 'tokenizer' if layout == 'diffusers' else model_dir
    for d in {model_dir, tok_dir}:
        d.mkdir()
    n = write_tiny_clip_tokenizer(tok_dir)
    CLIPTokenizer(str(tok_dir / 'vocab.json'), str(tok_dir / 'merges.txt'),
                  model_max_length=12).save_pretrained(str(tok_dir))
    torch.manual_seed(0)
    CLIPTextModel(CLIPTextConfig(vocab_size=n, hidden_size=32, intermediate_size=64, num_hidden_layers=2,
                                 num_attention_heads=2, max_position_embeddings=12,
                                 bos_token_id=n - 2, eos_token_id=n - 1, pad_token_id=n - 1)
                  ).save_pretrained(str(model_dir))
    enc = CLIPText(tmp_path if layout == 'diffusers' else model_dir)
    assert enc.dim == 32 and enc.max_length == 12
    tokens, mask = enc.encode(['open the drawer', 'close it'])
    assert tokens.shape == (2, 12, 32) and mask.shape == (2, 12)
    assert int(mask[0].sum()) > int(mask[1].sum())
    assert not torch.allclose(tokens[0], tokens[1])
