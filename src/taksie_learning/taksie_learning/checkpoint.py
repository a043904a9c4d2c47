"""Checkpoints as ``config.json`` + ``model.safetensors``: nothing is pickled, nothing is executed.

A checkpoint directory holds

- ``config.json``: ``{"kind": str, "version": int, "config": {field: value, ...}}``, the typed config
  dataclass the module is built from (nested dataclasses and tuples are restored as such);
- ``model.safetensors``: the module's ``state_dict`` (parameters and buffers), dtype kept, or
  with ``half=True`` its float32 parameters stored as float16 (about half the file; buffers such
  as normalisation statistics stay exact). Loading casts them back to the module's dtype, so the
  loaded model is the saved one with its parameters rounded to float16.

``kind`` and ``version`` come from the config class (``KIND`` / ``VERSION`` class attributes, else
its qualified name and 1), so a policy checkpoint cannot be loaded as an encoder by mistake.
Optimizer state for resumable training is saved the same way (tensors in safetensors, the rest in
JSON) by :func:`save_optimizer` / :func:`load_optimizer`.
"""
from __future__ import annotations

import dataclasses
import json
import os
import types
import typing
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, TypeVar

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file
from torch import nn

CONFIG_FILE = 'config.json'
WEIGHTS_FILE = 'model.safetensors'

C = TypeVar('C')
M = TypeVar('M', bound=nn.Module)


class CheckpointError(Exception):
    """A checkpoint file is missing, unreadable or does not match what is being loaded."""


def config_kind(config_cls: type) -> tuple[str, int]:
    """The ``(kind, version)`` pair written for configs of ``config_cls``."""
    kind = getattr(config_cls, 'KIND', f'{config_cls.__module__}.{config_cls.__qualname__}')
    return str(kind), int(getattr(config_cls, 'VERSION', 1))


def config_to_dict(config: Any) -> dict[str, Any]:
    """A dataclass instance as JSON-ready data (tuples become lists)."""
    if not dataclasses.is_dataclass(config) or isinstance(config, type):
        raise TypeError(f'config must be a dataclass instance, got {type(config).__name__}')
    return dataclasses.asdict(config)


def config_from_dict(config_cls: type[C], data: Mapping[str, Any], *, source: str = '') -> C:
    """Rebuild ``config_cls`` from :func:`config_to_dict` output; unknown or missing fields raise.

    Runs the class's ``__post_init__`` validation. ``source`` (a file name) is put in errors.
    """
    where = f' in {source}' if source else ''
    hints = typing.get_type_hints(config_cls)
    fields = {f.name: f for f in dataclasses.fields(config_cls) if f.init}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise CheckpointError(f'unknown {config_cls.__name__} field(s) {unknown}{where}')
    kwargs = {name: _coerce(hints[name], value, f'{name}{where}') for name, value in data.items()}
    try:
        return config_cls(**kwargs)
    except (TypeError, ValueError) as err:
        raise CheckpointError(f'invalid {config_cls.__name__}{where}: {err}') from err


def _coerce(hint: Any, value: Any, where: str) -> Any:
    """Undo JSON's flattening: dicts back into dataclasses, lists back into tuples."""
    if dataclasses.is_dataclass(hint) and isinstance(hint, type):
        if not isinstance(value, Mapping):
            raise CheckpointError(f'field {where}: expected an object for {hint.__name__}')
        return config_from_dict(hint, value)
    origin = typing.get_origin(hint)
    if origin is tuple and isinstance(value, list):
        args = typing.get_args(hint)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(args[0], v, where) for v in value)
        if args and len(args) == len(value):
            return tuple(_coerce(a, v, where) for a, v in zip(args, value))
        return tuple(value)
    if origin in (typing.Union, types.UnionType) and value is not None:
        for arg in typing.get_args(hint):
            if arg is not type(None):
                return _coerce(arg, value, where)
    return value


def _atomic_write_bytes(path: Path, data: bytes) -> None:
    tmp = path.with_name(path.name + '.tmp')
    tmp.write_bytes(data)
    os.replace(tmp, path)


def save_run_state(path: Path, state: Mapping[str, Any]) -> None:
    """A training run's state as JSON at ``path``, written atomically (tmp + rename): a run killed
    at any moment leaves the old state or the new one, never half of one."""
    _atomic_write_bytes(Path(path), (json.dumps(state, indent=1) + '\n').encode())


def _atomic_save_tensors(path: Path, tensors: dict[str, torch.Tensor],
                         metadata: dict[str, str] | None = None) -> None:
    tmp = path.with_name(path.name + '.tmp')
    save_file(tensors, str(tmp), metadata=metadata)
    os.replace(tmp, path)


def _unshared(state: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Detached, contiguous CPU tensors; storage shared between entries is copied (safetensors
    refuses shared storage)."""
    out: dict[str, torch.Tensor] = {}
    seen: set[int] = set()
    for key, value in state.items():
        t = value.detach().cpu().contiguous()
        ptr = t.untyped_storage().data_ptr()
        if t.numel() and ptr in seen:
            t = t.clone()
        seen.add(t.untyped_storage().data_ptr())
        out[key] = t
    return out


def read_config(directory: str | os.PathLike[str], config_cls: type[C]) -> C:
    """The config stored in ``directory/config.json``, checked against ``config_cls``'s kind."""
    path = Path(directory) / CONFIG_FILE
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError as err:
        raise CheckpointError(f'no checkpoint config: {path} does not exist') from err
    except (OSError, json.JSONDecodeError) as err:
        raise CheckpointError(f'cannot read {path}: {err}') from err
    if not isinstance(doc, dict) or not {'kind', 'version', 'config'} <= set(doc):
        raise CheckpointError(f'{path} lacks one of the fields "kind", "version", "config"')
    kind, version = config_kind(config_cls)
    if doc['kind'] != kind:
        raise CheckpointError(f'{path} holds kind {doc["kind"]!r}, expected {kind!r}')
    if doc['version'] != version:
        raise CheckpointError(f'{path} has version {doc["version"]}, this code reads version {version}')
    return config_from_dict(config_cls, doc['config'], source=str(path))


def save(directory: str | os.PathLike[str], config: Any, module: nn.Module, *,
         half: bool = False) -> Path:
    """Write ``config.json`` and ``model.safetensors`` for ``module`` built from ``config``.

    ``half``: store float32 parameters as float16 (for published weights; a run that resumes
    keeps float32). Creates ``directory`` if needed; each file is replaced atomically. Returns the
    directory.
    """
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    kind, version = config_kind(type(config))
    doc = {'kind': kind, 'version': version, 'config': config_to_dict(config)}
    tensors = _unshared(module.state_dict())
    if half:
        params = {name for name, _ in module.named_parameters()}
        tensors = {k: v.half() if k in params and v.dtype == torch.float32 else v
                   for k, v in tensors.items()}
    _atomic_save_tensors(out / WEIGHTS_FILE, tensors, {'kind': kind})
    _atomic_write_bytes(out / CONFIG_FILE, (json.dumps(doc, indent=2, sort_keys=True) + '\n').encode())
    return out


def load_state_dict_checked(module: nn.Module, state: Mapping[str, torch.Tensor], *, source: str,
                            key_prefix: str = '') -> None:
    """``module.load_state_dict(state)`` with errors that name ``source`` and the first bad key
    (as ``key_prefix + key``, i.e. as the file spells it when a prefix was stripped).

    Every key must be present with the same shape, and no other key. Values are cast to the
    module's dtypes.
    """
    expected = module.state_dict()
    missing = [key_prefix + k for k in expected if k not in state]
    unexpected = [key_prefix + k for k in state if k not in expected]
    if missing:
        raise CheckpointError(f'{source}: missing key {missing[0]!r} ({len(missing)} missing in all)')
    if unexpected:
        raise CheckpointError(f'{source}: unexpected key {unexpected[0]!r} '
                              f'({len(unexpected)} unexpected in all)')
    for key, value in state.items():
        if tuple(value.shape) != tuple(expected[key].shape):
            raise CheckpointError(f'{source}: key {key_prefix + key!r} has shape {tuple(value.shape)}, '
                                  f'the model expects {tuple(expected[key].shape)}')
    module.load_state_dict(dict(state), strict=False)


def load(directory: str | os.PathLike[str], config_cls: type[C],
         build_fn: Callable[[C], M]) -> tuple[C, M]:
    """Read a checkpoint written by :func:`save`: ``(config, module)``, the module in eval mode.

    ``build_fn(config)`` must build the (randomly initialised) module; its state is then
    replaced key for key from ``model.safetensors``.
    """
    config = read_config(directory, config_cls)
    path = Path(directory) / WEIGHTS_FILE
    try:
        state = load_file(str(path))
    except FileNotFoundError as err:
        raise CheckpointError(f'no weights: {path} does not exist') from err
    except (OSError, SafetensorError) as err:
        raise CheckpointError(f'cannot read {path}: {err}') from err
    module = build_fn(config)
    load_state_dict_checked(module, state, source=str(path))
    module.eval()
    return config, module


# --- optimizer state (resumable training) ------------------------------------------------------

OPTIMIZER_TENSORS = 'optimizer.safetensors'
OPTIMIZER_JSON = 'optimizer.json'


def save_optimizer(directory: str | os.PathLike[str], optimizer: torch.optim.Optimizer) -> None:
    """Write ``optimizer.state_dict()``: tensors to ``optimizer.safetensors`` (keys
    ``state.<param index>.<name>``), everything else to ``optimizer.json``."""
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    sd = optimizer.state_dict()
    tensors: dict[str, torch.Tensor] = {}
    scalars: dict[str, dict[str, Any]] = {}
    for index, entry in sd['state'].items():
        for name, value in entry.items():
            if isinstance(value, torch.Tensor):
                tensors[f'state.{index}.{name}'] = value
            else:
                scalars.setdefault(str(index), {})[name] = value
    _atomic_save_tensors(out / OPTIMIZER_TENSORS, _unshared(tensors))
    doc = {'param_groups': sd['param_groups'], 'scalars': scalars}
    _atomic_write_bytes(out / OPTIMIZER_JSON, (json.dumps(doc) + '\n').encode())


def load_optimizer(directory: str | os.PathLike[str], optimizer: torch.optim.Optimizer) -> None:
    """Restore what :func:`save_optimizer` wrote into ``optimizer`` (same parameter layout)."""
    src = Path(directory)
    json_path, tensor_path = src / OPTIMIZER_JSON, src / OPTIMIZER_TENSORS
    try:
        doc = json.loads(json_path.read_text())
        tensors = load_file(str(tensor_path))
    except (OSError, json.JSONDecodeError, SafetensorError) as err:
        raise CheckpointError(f'cannot read optimizer state in {src}: {err}') from err
    state: dict[int, dict[str, Any]] = {}
    for key, value in tensors.items():
        _, index, name = key.split('.', 2)
        state.setdefault(int(index), {})[name] = value
    for index, entry in doc['scalars'].items():
        state.setdefault(int(index), {}).update(entry)
    groups = doc['param_groups']
    current = optimizer.state_dict()['param_groups']
    if [len(g['params']) for g in groups] != [len(g['params']) for g in current]:
        raise CheckpointError(f'{json_path}: parameter groups do not match the optimizer '
                              f'({[len(g["params"]) for g in groups]} vs '
                              f'{[len(g["params"]) for g in current]} parameters)')
    for group in groups:  # JSON turned tuples (Adam's betas) into lists
        for key, value in group.items():
            if isinstance(value, list) and key != 'params':
                group[key] = tuple(value)
    optimizer.load_state_dict({'state': state, 'param_groups': groups})
