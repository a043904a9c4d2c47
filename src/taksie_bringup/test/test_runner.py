"""The graph runner with real processes: start, forward logs, stop, and report a node that dies."""
import io
import signal
import subprocess
import sys
import time

import pytest
import yaml

from taksie_bringup.runner import Graph, GraphError, find_config, load_graph, parse_graph

TWO = {'nodes': [{'name': 'a', 'package': 'taksie_sim_bridge', 'executable': 'node',
                  'parameters': {'camera_width': 64, 'camera_height': 64, 'real_time_factor': 1.0, 'gui': False},
                  'remappings': {'/sim/reset': '/a/reset'}},
                 {'name': 'b', 'package': 'taksie_evaluator', 'executable': 'node',
                  'parameters': {'encoder': '', 'kind': 'pixels'}}]}


def test_the_installed_sim_graph_names_the_four_nodes():
    specs = load_graph('sim')
    assert [s.name for s in specs] == ['sim_bridge', 'generator', 'evaluator', 'policy']
    cmd = load_graph('sim', {'policy.command_mode': 'twist'})[3].command()
    assert cmd[1:4] == ['--ros-args', '-r', '__node:=policy'] and 'command_mode:=twist' in cmd


@pytest.mark.parametrize('doc, match', [
    ({}, 'nodes'), ({'nodes': [{'package': 'x'}]}, 'executable'),
    ({'nodes': [{'package': 'a', 'executable': 'b', 'colour': 1}]}, 'unknown keys'),
    ({'nodes': [{'package': 'a', 'executable': 'b'}, {'package': 'a', 'executable': 'c'}]}, 'second node'),
    ({'nodes': [{'package': 'a', 'executable': 'b', 'params_file': 'nope.yaml'}]}, 'does not exist'),
])
def test_bad_graph_files_are_named(doc, match):
    with pytest.raises(GraphError, match=match):
        parse_graph(doc)


def test_unknown_config_and_override_are_named():
    with pytest.raises(GraphError, match='known: sim'):
        find_config('nosuch')
    with pytest.raises(GraphError, match='no node'):
        parse_graph(TWO, overrides={'c.x': 1})


def test_starts_forwards_logs_and_stops_every_node():
    out = io.StringIO()
    graph = Graph(parse_graph(TWO), domain=91, out=out).start()
    try:
        end = time.monotonic() + 60
        while not ('[a] ' in out.getvalue() and '[b] ' in out.getvalue()):
            assert time.monotonic() < end, out.getvalue()
            assert graph.exited() is None, out.getvalue()
            time.sleep(0.1)
    finally:
        codes = graph.stop()
    assert set(codes) == {'a', 'b'} and all(code is not None for code in codes.values())
    assert 'progress evaluator up' in out.getvalue()


def test_the_executable_stops_the_graph_when_a_node_dies(tmp_path):
    bad = {'nodes': [TWO['nodes'][0], {'name': 'broken', 'package': 'taksie_evaluator', 'executable': 'node',
                                        'parameters': {'encoder': str(tmp_path / 'missing')}}]}
    path = tmp_path / 'g.yaml'
    path.write_text(yaml.safe_dump(bad))
    proc = subprocess.run([sys.executable, '-m', 'taksie_bringup.runner', str(path), '--domain', '92'],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1
    assert "node 'broken' exited" in proc.stderr
    assert 'config.json' in proc.stdout  # the dying node's own error was forwarded


def test_ctrl_c_stops_the_graph_cleanly(tmp_path):
    path = tmp_path / 'g.yaml'
    path.write_text(yaml.safe_dump({'nodes': [TWO['nodes'][1]]}))
    proc = subprocess.Popen([sys.executable, '-m', 'taksie_bringup.runner', str(path), '--domain', '93'],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    end = time.monotonic() + 60
    lines = []
    while not any('evaluator up' in line for line in lines):
        assert time.monotonic() < end and proc.poll() is None
        lines.append(proc.stdout.readline())
    proc.send_signal(signal.SIGINT)
    out, _ = proc.communicate(timeout=30)
    assert proc.returncode == 0 and 'graph: stopped b' in out
