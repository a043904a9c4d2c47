import json
from dataclasses import dataclass, field
from typing import ClassVar

import pytest
import torch
from safetensors.torch import load_file, save_file
from torch import nn

from taksie_learning import checkpoint
from taksie_learning.checkpoint import CheckpointError


@dataclass(frozen=True)
class Inner:
    channels: tuple[int, ...] = (4, 8)


@dataclass(frozen=True)
class NetConfig:
    KIND: ClassVar[str] = 'test.net'
    VERSION: ClassVar[int] = 3
    inner: Inner = field(default_factory=Inner)
    out: int = 3
    name: str | None = None

    def __post_init__(self) -> None:
        if self.out < 1:
            raise ValueError(f'out: must be positive, got {self.out}')


@dataclass(frozen=True)
class OtherConfig:
    out: int = 3


class Net(nn.Module):
    def __init__(self, config: NetConfig) -> None:
        super().__init__()
        a, b = config.inner.channels
        self.conv = nn.Conv2d(a, b, 3)
        self.norm = nn.BatchNorm1d(b)
        self.head = nn.Linear(b, config.out).to(torch.float64)


def build(config: NetConfig) -> Net:
    return Net(config)


def _trained_net(config: NetConfig) -> Net:
    torch.manual_seed(1)
    net = Net(config)
    net.norm.running_mean.uniform_()
    net.norm.num_batches_tracked += 7
    return net


def test_save_load_is_bit_exact(tmp_path):
    config = NetConfig(inner=Inner((2, 6)), out=5, name='x')
    net = _trained_net(config)
    checkpoint.save(tmp_path, config, net)
    torch.manual_seed(2)  # the rebuilt module starts from other random weights
    loaded_config, loaded = checkpoint.load(tmp_path, NetConfig, build)
    assert loaded_config == config and isinstance(loaded_config.inner.channels, tuple)
    assert not loaded.training
    src, dst = net.state_dict(), loaded.state_dict()
    assert src.keys() == dst.keys()
    for key in src:
        assert src[key].dtype == dst[key].dtype, key
        assert torch.equal(src[key], dst[key]), key
    doc = json.loads((tmp_path / 'config.json').read_text())
    assert (doc['kind'], doc['version']) == ('test.net', 3)


def test_half_stores_float32_parameters_as_float16_and_loads_them_rounded(tmp_path):
    config = NetConfig(inner=Inner((2, 6)), out=5)
    net = _trained_net(config)
    checkpoint.save(tmp_path / 'full', config, net)
    checkpoint.save(tmp_path / 'half', config, net, half=True)
    stored = load_file(str(tmp_path / 'half' / 'model.safetensors'))
    assert stored['conv.weight'].dtype == torch.float16
    assert stored['head.weight'].dtype == torch.float64  # only float32 parameters shrink
    assert stored['norm.running_mean'].dtype == torch.float32  # buffers (statistics) stay exact
    full = (tmp_path / 'full' / 'model.safetensors').stat().st_size
    assert (tmp_path / 'half' / 'model.safetensors').stat().st_size < full
    _, loaded = checkpoint.load(tmp_path / 'half', NetConfig, build)
    src, dst = net.state_dict(), loaded.state_dict()
    for key in src:
        assert src[key].dtype == dst[key].dtype, key  # cast back to the module's dtypes
        if src[key].dtype == torch.float32 and key in dict(net.named_parameters()):
            assert torch.equal(dst[key], src[key].half().float()), key
        else:
            assert torch.equal(dst[key], src[key]), key
    assert not torch.equal(loaded.conv.weight, net.conv.weight)  # the rounding is real


def test_kind_and_version_are_checked(tmp_path):
    checkpoint.save(tmp_path, NetConfig(), _trained_net(NetConfig()))
    with pytest.raises(CheckpointError, match=r"config\.json.*'test\.net'"):
        checkpoint.load(tmp_path, OtherConfig, lambda c: nn.Linear(1, 1))
    doc = json.loads((tmp_path / 'config.json').read_text())
    doc['version'] = 2
    (tmp_path / 'config.json').write_text(json.dumps(doc))
    with pytest.raises(CheckpointError, match='version 2'):
        checkpoint.load(tmp_path, NetConfig, build)


def test_bad_config_fields_are_named(tmp_path):
    checkpoint.save(tmp_path, NetConfig(), _trained_net(NetConfig()))
    path = tmp_path / 'config.json'
    doc = json.loads(path.read_text())
    doc['config']['bogus'] = 1
    path.write_text(json.dumps(doc))
    with pytest.raises(CheckpointError, match=r"\['bogus'\].*config\.json"):
        checkpoint.load(tmp_path, NetConfig, build)
    del doc['config']['bogus']
    doc['config']['out'] = 0
    path.write_text(json.dumps(doc))
    with pytest.raises(CheckpointError, match='out: must be positive'):
        checkpoint.load(tmp_path, NetConfig, build)


def test_missing_unexpected_and_misshapen_keys_are_named(tmp_path):
    config = NetConfig()
    checkpoint.save(tmp_path, config, _trained_net(config))
    weights = tmp_path / 'model.safetensors'
    state = load_file(str(weights))

    save_file({k: v for k, v in state.items() if k != 'conv.bias'}, str(weights))
    with pytest.raises(CheckpointError, match=r"model\.safetensors: missing key 'conv\.bias'"):
        checkpoint.load(tmp_path, NetConfig, build)

    save_file({**state, 'extra.weight': torch.zeros(1)}, str(weights))
    with pytest.raises(CheckpointError, match=r"unexpected key 'extra\.weight'"):
        checkpoint.load(tmp_path, NetConfig, build)

    save_file({**state, 'head.weight': torch.zeros(2, 8, dtype=torch.float64)}, str(weights))
    with pytest.raises(CheckpointError, match=r"model\.safetensors: key 'head\.weight' has shape \(2, 8\)"):
        checkpoint.load(tmp_path, NetConfig, build)


def test_missing_files_are_named(tmp_path):
    with pytest.raises(CheckpointError, match='config.json does not exist'):
        checkpoint.load(tmp_path, NetConfig, build)
    checkpoint.save(tmp_path, NetConfig(), _trained_net(NetConfig()))
    (tmp_path / 'model.safetensors').unlink()
    with pytest.raises(CheckpointError, match='model.safetensors does not exist'):
        checkpoint.load(tmp_path, NetConfig, build)


def test_optimizer_state_round_trip_continues_identically(tmp_path):
    torch.manual_seed(0)
    net = nn.Linear(4, 2)
    opt = torch.optim.AdamW(net.parameters(), lr=1e-2, betas=(0.8, 0.95))
    x = torch.randn(8, 4)
    for _ in range(3):
        opt.zero_grad()
        net(x).pow(2).sum().backward()
        opt.step()
    checkpoint.save_optimizer(tmp_path, opt)
    twin = nn.Linear(4, 2)
    twin.load_state_dict(net.state_dict())
    twin_opt = torch.optim.AdamW(twin.parameters(), lr=5.0)
    checkpoint.load_optimizer(tmp_path, twin_opt)
    assert twin_opt.param_groups[0]['lr'] == 1e-2 and twin_opt.param_groups[0]['betas'] == (0.8, 0.95)
    for model, o in ((net, opt), (twin, twin_opt)):
        o.zero_grad()
        model(x).pow(2).sum().backward()
        o.step()
    for a, b in zip(net.parameters(), twin.parameters()):
        assert torch.equal(a, b)

    wrong = torch.optim.AdamW([nn.Parameter(torch.zeros(1))])
    with pytest.raises(CheckpointError, match='parameter groups do not match'):
        checkpoint.load_optimizer(tmp_path, wrong)


def test_run_state_is_written_whole_or_not_at_all(tmp_path, monkeypatch):
    path = tmp_path / 'train_state.json'
    checkpoint.save_run_state(path, {'step': 1})
    assert json.loads(path.read_text()) == {'step': 1} and not list(tmp_path.glob('*.tmp'))

    def killed(src, dst):  # the process dies between writing the new state and the rename
        raise KeyboardInterrupt
    monkeypatch.setattr(checkpoint.os, 'replace', killed)
    with pytest.raises(KeyboardInterrupt):
        checkpoint.save_run_state(path, {'step': 2})
    assert json.loads(path.read_text()) == {'step': 1}  # the old state, whole
