"""Starting and stopping nodes of this workspace as processes, the way `ros2 run` would: the one
place a node's command line is built (`command`), for the graph runner and the benchmarks."""

import os
import signal
import subprocess
from pathlib import Path

import yaml
from ament_index_python.packages import PackageNotFoundError, get_package_prefix


def executable(package: str, name: str) -> Path:
    try:
        path = Path(get_package_prefix(package)) / 'lib' / package / name
    except PackageNotFoundError as err:
        raise FileNotFoundError(f'package {package!r} is not built or not sourced') from err
    if not os.access(path, os.X_OK):
        raise FileNotFoundError(f'no executable {name!r} in package {package!r} ({path})')
    return path


def ros_value(value) -> str:
    """A parameter value as `-p name:=value` takes it (YAML): booleans lower case, lists in
    brackets, a string quoted where YAML would read it as something else."""
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, (list, tuple)):
        return '[' + ','.join(ros_value(v) for v in value) + ']'
    if isinstance(value, str):
        try:
            plain = value != '' and yaml.safe_load(value) == value
        except yaml.YAMLError:
            plain = False
        return value if plain else "'" + value.replace("'", "''") + "'"  # a string, as YAML reads it
    return str(value)


def command(package: str, name: str, params: dict | None = None, *, node_name: str | None = None,
            params_file: Path | str | None = None, remappings: dict | None = None) -> list[str]:
    """`ros2 run package name --ros-args [-r __node:=N] [--params-file f] -p k:=v ... -r a:=b ...`."""
    cmd = [str(executable(package, name)), '--ros-args']
    if node_name:
        cmd += ['-r', f'__node:={node_name}']
    if params_file:
        cmd += ['--params-file', str(params_file)]
    for key, value in (params or {}).items():
        cmd += ['-p', f'{key}:={ros_value(value)}']
    for src, dst in (remappings or {}).items():
        cmd += ['-r', f'{src}:={dst}']
    return cmd


def start(package: str, name: str, params: dict | None = None, *, params_file: Path | None = None,
          log=None) -> subprocess.Popen:
    """:func:`command` in its own process group."""
    return subprocess.Popen(command(package, name, params, params_file=params_file), stdout=log,
                            stderr=subprocess.STDOUT if log else None, start_new_session=True)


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
