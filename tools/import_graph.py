#!/usr/bin/env python3
"""The import graph of `src/`'s packages, drawn by layer, and the layering rule it must keep.

    python tools/import_graph.py                 # prints the edges, writes docs/figures/import_graph.png
    python tools/import_graph.py --check         # exit 1 naming every import against the layers

Layers, bottom to top: the ROS-free core (`taksie_common`); the ROS layer and the learned parts
(`taksie_ros`, `taksie_learning`); the nodes (sim bridge, evaluator, generator, policy); the
demonstrations (which drive the sim bridge); bringup (the graph and its evaluation). A package
may import only packages of lower layers, and no other package's private names (a leading `_`).
"""
from __future__ import annotations

import argparse
import ast
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LAYERS = [
    ['taksie_common'],
    ['taksie_ros', 'taksie_learning'],
    ['taksie_sim_bridge', 'taksie_evaluator', 'taksie_generator', 'taksie_policy'],
    ['taksie_demos'],
    ['taksie_bringup'],
]
LAYER = {pkg: i for i, names in enumerate(LAYERS) for pkg in names}


def imports(src: Path = ROOT / 'src') -> dict[str, dict[str, list[str]]]:
    """{package: {imported package: [where, as 'file:line name']}} for the project's packages."""
    graph: dict[str, dict[str, list[str]]] = {}
    for pkg_dir in sorted(p for p in src.iterdir() if (p / 'package.xml').exists()):
        pkg = pkg_dir.name
        edges = graph.setdefault(pkg, {})
        for f in sorted((pkg_dir / pkg).rglob('*.py')):
            for node in ast.walk(ast.parse(f.read_text())):
                if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                    modules = [(node.module, [a.name for a in node.names])]
                elif isinstance(node, ast.Import):
                    modules = [(a.name, []) for a in node.names]
                else:
                    continue
                for module, names in modules:
                    top = module.split('.')[0]
                    if top.startswith('taksie_') and top != pkg:
                        where = f'{f.relative_to(ROOT)}:{node.lineno}'
                        edges.setdefault(top, []).extend(
                            [f'{where} {module}'] + [f'{where} {module}.{n}' for n in names if n.startswith('_')])
    return graph


def violations(graph: dict) -> list[str]:
    out = []
    for pkg, edges in graph.items():
        if pkg not in LAYER:
            out.append(f'{pkg} has no layer in tools/import_graph.py')
            continue
        for dep, wheres in edges.items():
            if LAYER.get(dep, len(LAYERS)) >= LAYER[pkg]:
                out.append(f'{pkg} (layer {LAYER[pkg]}) imports {dep} (layer {LAYER.get(dep)}): {wheres[0]}')
            out += [f'{pkg} imports a private name: {w}' for w in wheres
                    if w.rsplit('.', 1)[-1].startswith('_') or '._' in w.split(' ', 1)[1]]
    return out


def draw(graph: dict, path: Path) -> Path:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    pos = {pkg: ((i - (len(names) - 1) / 2) * 2.6, layer) for layer, names in enumerate(LAYERS)
           for i, pkg in enumerate(names)}
    fig, ax = plt.subplots(figsize=(10, 5.5))
    for pkg, edges in graph.items():
        for dep in edges:
            (x0, y0), (x1, y1) = pos[pkg], pos[dep]
            ax.annotate('', xy=(x1, y1 + 0.12), xytext=(x0, y0 - 0.12),
                        arrowprops=dict(arrowstyle='->', color='0.55', lw=0.8, shrinkA=6, shrinkB=6))
    names = ['ROS-free core', 'ROS layer, learned parts', 'nodes', 'demonstrations', 'bringup']
    for pkg, (x, y) in pos.items():
        ax.text(x, y, pkg, ha='center', va='center', fontsize=9,
                bbox=dict(boxstyle='round', fc='#e8f0fe' if LAYER[pkg] else '#e6f4ea', ec='0.4'))
    for layer, name in enumerate(names):
        ax.text(-6.2, layer, name, ha='left', va='center', fontsize=8, color='0.35')
    ax.set_xlim(-6.4, 5.6)
    ax.set_ylim(-0.6, len(LAYERS) - 0.4)
    ax.axis('off')
    ax.set_title('imports between the packages of src/ (an arrow: "imports")', fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--check', action='store_true', help='only check the layering')
    ap.add_argument('--out', type=Path, default=ROOT / 'docs' / 'figures' / 'import_graph.png')
    args = ap.parse_args(argv)
    graph = imports()
    bad = violations(graph)
    for line in bad:
        print(f'import_graph: {line}', file=sys.stderr)
    if not args.check:
        for pkg, edges in graph.items():
            print(f'{pkg} -> {", ".join(sorted(edges)) or "(nothing)"}')
        print(f'wrote {draw(graph, args.out)}')
    return 1 if bad else 0


if __name__ == '__main__':
    sys.exit(main())
