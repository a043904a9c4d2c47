"""`ros2 run taksie_bringup graph CONFIG`: start a node graph from a YAML file, as `ros2 launch` would.

    graph sim            # the installed config/sim.yaml: sim bridge, generator, evaluator, policy
    graph my_graph.yaml --set policy.command_mode=twist --domain 7

The YAML lists the nodes, each a separate process (`ros2 run PACKAGE EXECUTABLE --ros-args ...`):

    nodes:
      - name: policy                  # node name (also the log prefix)
        package: taksie_policy
        executable: node
        parameters: {control_rate: 15.0}
        remappings: {/target_pose: /cartesian_impedance_controller/target_pose}
        params_file: my_policy.yaml   # optional, relative to the YAML

Every line a node prints is forwarded with its name in front. Ctrl-C (or SIGTERM) stops every node
with SIGINT, then SIGKILL after a grace period; when a node exits by itself the others are stopped
and the runner exits 1 naming it.
"""
from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import yaml
from ament_index_python.packages import PackageNotFoundError, get_package_share_directory

from taksie_ros.launch import command


class GraphError(ValueError):
    """A graph file that cannot be run, with the reason."""


@dataclass(frozen=True)
class NodeSpec:
    name: str
    package: str
    executable: str
    parameters: dict = field(default_factory=dict)
    remappings: dict = field(default_factory=dict)
    params_file: str | None = None

    def command(self) -> list[str]:
        return command(self.package, self.executable, self.parameters, node_name=self.name,
                       params_file=self.params_file, remappings=self.remappings)


def find_config(name: str) -> Path:
    """A YAML path, or the name of a config installed with this package (``sim`` -> config/sim.yaml)."""
    path = Path(name)
    if path.suffix in ('.yaml', '.yml') or path.exists():
        if not path.is_file():
            raise GraphError(f'no graph file {path}')
        return path
    try:
        share = Path(get_package_share_directory('taksie_bringup')) / 'config'
    except PackageNotFoundError as err:
        raise GraphError('taksie_bringup is not installed; give a YAML path') from err
    path = share / f'{name}.yaml'
    if not path.is_file():
        known = sorted(p.stem for p in share.glob('*.yaml'))
        raise GraphError(f'no installed graph {name!r} (known: {", ".join(known)})')
    return path


def parse_graph(doc, *, base: Path = Path('.'), overrides: dict | None = None) -> list[NodeSpec]:
    """Node specs from a loaded YAML document; ``overrides`` maps ``node.param`` to a value."""
    if not isinstance(doc, dict) or not isinstance(doc.get('nodes'), list) or not doc['nodes']:
        raise GraphError('a graph file needs a non-empty list "nodes"')
    specs, names = [], set()
    for i, entry in enumerate(doc['nodes']):
        if not isinstance(entry, dict):
            raise GraphError(f'nodes[{i}]: expected a mapping, got {entry!r}')
        unknown = set(entry) - {'name', 'package', 'executable', 'parameters', 'remappings', 'params_file'}
        if unknown:
            raise GraphError(f'nodes[{i}]: unknown keys {sorted(unknown)}')
        for key in ('package', 'executable'):
            if not isinstance(entry.get(key), str) or not entry[key]:
                raise GraphError(f'nodes[{i}]: "{key}" is required')
        name = entry.get('name') or entry['package']
        if name in names:
            raise GraphError(f'nodes[{i}]: a second node named {name!r}')
        names.add(name)
        for key in ('parameters', 'remappings'):
            if not isinstance(entry.get(key, {}), dict):
                raise GraphError(f'nodes[{i}] ({name}): "{key}" must be a mapping')
        params_file = entry.get('params_file')
        if params_file is not None:
            params_file = str((base / params_file).resolve())
            if not Path(params_file).is_file():
                raise GraphError(f'nodes[{i}] ({name}): params_file {params_file} does not exist')
        specs.append(NodeSpec(name, entry['package'], entry['executable'], dict(entry.get('parameters') or {}),
                              dict(entry.get('remappings') or {}), params_file))
    apply_overrides(specs, overrides or {})
    return specs


def apply_overrides(specs: list[NodeSpec], overrides: dict, *, strict: bool = True) -> None:
    """Set ``node.param`` -> value on the named nodes; an unknown node raises unless not ``strict``."""
    for key, value in overrides.items():
        node, _, param = key.partition('.')
        match = [s for s in specs if s.name == node]
        if not param or (strict and not match):
            raise GraphError(f'--set {key}: no node {node!r} (nodes: {", ".join(s.name for s in specs)})')
        for spec in match:
            spec.parameters[param] = value


def load_graph(name: str, overrides: dict | None = None) -> list[NodeSpec]:
    path = find_config(name)
    try:
        doc = yaml.safe_load(path.read_text())
    except yaml.YAMLError as err:
        raise GraphError(f'{path}: not valid YAML: {err}') from err
    return parse_graph(doc, base=path.parent, overrides=overrides)


class Graph:
    """The processes of a node graph: start, watch, stop. A context manager."""

    def __init__(self, specs: list[NodeSpec], *, domain: int | None = None, out=None,
                 env: dict | None = None, cwd: str | None = None) -> None:
        self.specs = specs
        self.env = dict(os.environ, **(env or {}))
        if domain is not None:
            self.env['ROS_DOMAIN_ID'] = str(domain)
        self.out = out or sys.stdout
        self.cwd = cwd
        self.procs: dict[str, subprocess.Popen] = {}
        self._threads: list[threading.Thread] = []
        self._lock = threading.Lock()

    def start(self) -> 'Graph':
        for spec in self.specs:
            cmd = spec.command()  # raises FileNotFoundError naming a missing package / executable
            proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=self.env,
                                    cwd=self.cwd, start_new_session=True, text=True, bufsize=1)
            self.procs[spec.name] = proc
            thread = threading.Thread(target=self._forward, args=(spec.name, proc), daemon=True)
            thread.start()
            self._threads.append(thread)
        return self

    def _forward(self, name: str, proc: subprocess.Popen) -> None:
        for line in proc.stdout:
            with self._lock:
                self.out.write(f'[{name}] {line}')
                self.out.flush()

    def exited(self) -> tuple[str, int] | None:
        """(name, exit code) of the first node found to have exited, or None."""
        for name, proc in self.procs.items():
            if proc.poll() is not None:
                return name, proc.returncode
        return None

    def stop(self, grace: float = 10.0) -> dict[str, int]:
        """SIGINT to every node still running, SIGKILL to those alive after ``grace`` s."""
        for proc in self.procs.values():
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGINT)
        end = time.monotonic() + grace
        for proc in self.procs.values():
            try:
                proc.wait(max(0.0, end - time.monotonic()))
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
        for thread in self._threads:
            thread.join(timeout=2.0)
        return {name: proc.returncode for name, proc in self.procs.items()}

    def __enter__(self) -> 'Graph':
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


def parse_set(items: list[str]) -> dict:
    out = {}
    for item in items:
        key, sep, value = item.partition('=')
        if not sep:
            raise GraphError(f'--set {item}: expected NODE.PARAM=VALUE')
        out[key] = yaml.safe_load(value)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('config', help='a graph YAML, or the name of an installed one (sim)')
    ap.add_argument('--set', action='append', default=[], metavar='NODE.PARAM=VALUE',
                    help='override a node parameter (YAML value)')
    ap.add_argument('--domain', type=int, default=None, help='ROS_DOMAIN_ID for every node')
    args = ap.parse_args(argv)
    try:
        specs = load_graph(args.config, parse_set(args.set))
        graph = Graph(specs, domain=args.domain)
        graph.start()
    except (GraphError, FileNotFoundError) as err:
        ap.exit(2, f'graph: error: {err}\n')
    stopping = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stopping.set())
    print(f'graph: started {", ".join(s.name for s in specs)}; Ctrl-C stops them', flush=True)
    died = None
    while not stopping.is_set() and died is None:
        stopping.wait(0.2)
        died = graph.exited()
    codes = graph.stop()
    if died is not None:
        print(f'graph: node {died[0]!r} exited with code {died[1]}; stopped the others', file=sys.stderr)
        return 1
    print('graph: stopped ' + ', '.join(f'{n} ({c})' for n, c in codes.items()), flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
