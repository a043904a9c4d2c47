"""The tree as a newcomer reads it: every package a Python package, every import of another
project package declared in package.xml (so that `rosdep` and colcon order the builds right)."""

import re
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / 'src'
PACKAGES = sorted(p.name for p in SRC.iterdir() if (p / 'package.xml').exists())
IMPORT = re.compile(r'^\s*(?:from|import)\s+(taksie_[a-z_]+)', re.M)


@pytest.mark.parametrize('name', PACKAGES)
def test_each_package_is_a_python_package_and_declares_what_it_imports(name):
    module = SRC / name / name
    assert (module / '__init__.py').exists(), f'{module} has no __init__.py'
    used = {m for f in module.rglob('*.py') for m in IMPORT.findall(f.read_text())} - {name}
    root = ET.parse(SRC / name / 'package.xml').getroot()
    declared = {e.text for tag in ('depend', 'exec_depend') for e in root.iter(tag)}
    assert used <= declared, f'{name} imports {sorted(used - declared)} without declaring it in package.xml'


# The modules that talk ROS: nodes, the programs that run graphs, and the ROS layer itself.
# Everything else (cores, models, trainings, the sim, bag I/O) imports without rclpy.
ROS_MODULES = {
    'taksie_ros': {'*'},
    'taksie_sim_bridge': {'node', 'bench', 'open_drawer', 'client'},
    'taksie_policy': {'node', 'bench'},
    'taksie_evaluator': {'node', 'bench'},
    'taksie_generator': {'node'},
    'taksie_demos': {'teleop', 'recorder', 'replay', 'operator_node', 'generate', 'bench'},
    'taksie_bringup': {'evaluate', 'experimenter', 'say'},
}
BLOCKER = r'''
import importlib, re, sys
ROS = re.compile(r'^(rclpy|rcl_interfaces|builtin_interfaces|rosidl\w*|rmw\w*|std_srvs|\w+_msgs)(\.|$)')
class NoRos:
    def find_spec(self, name, path=None, target=None):
        if ROS.match(name):
            raise ImportError(f'{name} (ROS) is not available')
sys.meta_path.insert(0, NoRos())
failed = []
for name in sys.argv[1:]:
    try:
        importlib.import_module(name)
    except ImportError as err:
        failed.append(f'{name}: {err}')
print('\n'.join(failed))
sys.exit(1 if failed else 0)
'''


def test_the_ros_free_modules_import_without_ros():
    names = []
    for pkg in PACKAGES:
        skip = ROS_MODULES.get(pkg, set())
        if '*' in skip:
            continue
        for f in sorted((SRC / pkg / pkg).rglob('*.py')):
            parts = f.relative_to(SRC / pkg).with_suffix('').parts
            if parts[-1] == '__init__':
                parts = parts[:-1]
            if len(parts) > 1 and parts[1] not in skip:
                names.append('.'.join(parts))
    assert {'taksie_learning.episodes', 'taksie_common.bags', 'taksie_demos.skills.desk'} <= set(names)
    run = subprocess.run([sys.executable, '-c', BLOCKER, *names], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stdout + run.stderr[-2000:]


# Each node's parameter file lists the node's parameters with the node's own defaults.
PARAMETER_FILES = {
    'taksie_sim_bridge/config/sim_bridge.yaml': ('taksie_sim_bridge.node', 'sim_bridge'),
    'taksie_evaluator/config/evaluator.yaml': ('taksie_evaluator.node', 'evaluator'),
    'taksie_generator/config/generator.yaml': ('taksie_generator.node', 'generator'),
    'taksie_policy/config/policy.yaml': ('taksie_policy.node', 'policy'),
    'taksie_demos/config/replay.yaml': ('taksie_demos.replay', 'replay'),
}


@pytest.mark.parametrize('path', sorted(PARAMETER_FILES))
def test_each_parameter_file_matches_its_node(path):
    import importlib

    import yaml
    module, node = PARAMETER_FILES[path]
    # a parameter declared by type only (no default, e.g. an unset string array) is not listed
    declared = {name: default for name, (default, _) in importlib.import_module(module).PARAMETERS.items()
                if isinstance(default, (bool, int, float, str, list))}
    listed = yaml.safe_load((SRC / path).read_text())[node]['ros__parameters']
    assert sorted(listed) == sorted(declared), f'{path} lists {sorted(set(listed) ^ set(declared))} unlike {module}'
    differ = {k: (listed[k], declared[k]) for k in declared if listed[k] != declared[k]}
    assert not differ, f'{path}: (file, node) defaults differ: {differ}'


def _import_graph():
    import importlib.util
    spec = importlib.util.spec_from_file_location('import_graph', SRC.parent / 'tools' / 'import_graph.py')
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_packages_import_only_lower_layers_and_no_private_names():
    tool = _import_graph()
    graph = tool.imports()
    assert set(graph) == set(PACKAGES) and not graph['taksie_common']
    assert tool.violations(graph) == []
    # the rule bites: an upward import and a private name are both named
    bad = tool.violations({'taksie_common': {'taksie_policy': ['a.py:1 taksie_policy.core']},
                           'taksie_bringup': {'taksie_demos': ['b.py:2 taksie_demos.operator',
                                                               'b.py:2 taksie_demos.operator._plan']}})
    assert len(bad) == 2 and 'layer 0' in bad[0] and 'private' in bad[1]


def test_no_module_over_500_lines_and_no_function_over_80():
    """The sizes at which a module or a function stops being read in one go (tests aside)."""
    import ast
    too_long = []
    for path in sorted(SRC.glob('*/*/*.py')) + sorted(SRC.glob('*/*/*/*.py')):
        if '/test/' in str(path):
            continue
        text = path.read_text()
        if len(text.splitlines()) > 500:
            too_long.append(f'{path.relative_to(SRC)}: {len(text.splitlines())} lines')
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and node.end_lineno - node.lineno >= 80:
                too_long.append(f'{path.relative_to(SRC)}: {node.name}() {node.end_lineno - node.lineno + 1} lines')
    assert not too_long, too_long
