"""Named uint8 / int64 arrays and a JSON description in one ``.safetensors`` file (nothing pickled):
the files that carry generated subgoals and closed-loop requests between this project's tools."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from safetensors import SafetensorError, safe_open
from safetensors.numpy import save_file


def write(path: Path, arrays: dict[str, np.ndarray], made: dict) -> None:
    """Writes ``arrays`` and ``made`` (JSON under the metadata key ``made``) to ``path`` atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + '.tmp')
    save_file({k: np.ascontiguousarray(v) for k, v in arrays.items()}, str(tmp),
              metadata={'made': json.dumps(made, sort_keys=True)})
    tmp.replace(path)


def read(path: Path, what: str, maker: str, error: type[Exception]) -> tuple[dict[str, np.ndarray], dict]:
    """(arrays, made) from ``path``; ``error`` names a missing file, one that is not a readable
    ``what`` and one without the ``made`` description that ``maker`` writes."""
    path = Path(path)
    if not path.is_file():
        raise error(f'{path}: no such {what} (make one with {maker})')
    try:
        with safe_open(str(path), framework='np') as f:
            made = json.loads((f.metadata() or {}).get('made', 'null'))
            arrays = {k: f.get_tensor(k) for k in f.keys()}
    except (SafetensorError, OSError, ValueError) as err:
        raise error(f'{path}: not a readable {what} ({err})') from err
    if not isinstance(made, dict):
        raise error(f'{path}: no "made" metadata; not written by {maker}')
    return arrays, made
