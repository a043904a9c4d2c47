"""The tree as a newcomer reads it: every package a Python package, every import of another
project package declared in package.xml (so that `rosdep` and colcon order the builds right)."""

import re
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
