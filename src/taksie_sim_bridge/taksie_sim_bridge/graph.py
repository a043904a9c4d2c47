"""Starting and stopping nodes of this workspace as processes, the way `ros2 run` would."""

import os
import signal
import subprocess
from pathlib import Path

from ament_index_python.packages import PackageNotFoundError, get_package_prefix


def executable(package: str, name: str) -> Path:
    try:
        path = Path(get_package_prefix(package)) / 'lib' / package / name
    except PackageNotFoundError as err:
        raise FileNotFoundError(f'package {package!r} is not built or not sourced') from err
    if not os.access(path, os.X_OK):
        raise FileNotFoundError(f'no executable {name!r} in package {package!r} ({path})')
    return path


def start(package: str, name: str, params: dict | None = None, *, params_file: Path | None = None,
          log=None) -> subprocess.Popen:
    """`ros2 run package name --ros-args [--params-file f] -p k:=v ...` in its own process group."""
    cmd = [str(executable(package, name)), '--ros-args']
    if params_file is not None:
        cmd += ['--params-file', str(params_file)]
    for key, value in (params or {}).items():
        if isinstance(value, bool):
            value = str(value).lower()
        cmd += ['-p', f'{key}:={value}']
    return subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT if log else None,
                            start_new_session=True)


def stop(proc: subprocess.Popen, timeout: float = 10.0) -> int:
    """SIGINT (what Ctrl-C sends), then SIGKILL if it will not go."""
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGINT)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    return proc.returncode
