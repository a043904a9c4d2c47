"""The methods `evaluate` compares (TaKSIE, its baselines and ablations) and the node graph each runs."""
from __future__ import annotations

from dataclasses import dataclass, field

from .runner import NodeSpec, apply_overrides

CHAIN_LENGTH = 5
CHAIN_GOALS = ('generated', 'language')  # chains need no demo: its scene is random


@dataclass(frozen=True)
class Method:
    name: str
    description: str
    goals: str  # 'generated', 'keyframes' (demo), 'final' (demo), 'language'
    generator: dict | None = None  # generator node parameters; None: no generator
    evaluator: dict | None = None  # evaluator node parameters; None: no evaluator
    policy: dict = field(default_factory=dict)


FIXED = {'delta': 1.0, 'lambda': 20}  # never "reached": a new subgoal every 20 steps (SuSIE)
# The paper's lambda = 20 fits its 16-step keyframe intervals. Ours, the operator's waypoints on the
# held-out demos, are a median 25 steps apart (p90 39, p95 44, longest 64): a subgoal may be held 60
# steps before a new one (timeouts alone at lambda 20 completed 20 of 35 lifts against 24; README).
PROGRESS = {'lambda': 60}
# Generated subgoals: one interval ahead (the waypoints' mean, 26 steps), a new one every 30 steps
# unless one is reached at 0.98. At delta 0.96 a subgoal close to the current frame counted as
# reached at once (a median 21 subgoals in a failed rollout); `sim_check --goals generated` on 68
# held-out starts: lambda 60 / delta 0.96 39, 0.98 40, 0.99 39, lambda 30 / delta 0.98 44 (README).
# With the short-window policy a grid on the validation starts of bags/val (lambda 20-60, delta
# 0.98 / 0.99) found nothing better beyond the sampling seed's noise (README, 24 December).
GENERATED = {'lambda': 30, 'delta': 0.98}
METHODS = {m.name: m for m in (
    Method('taksie', 'TaKSIE: progress keyframes, evaluator, progress encoder, negative prompts',
           'generated', {}, GENERATED),
    Method('fixed20', 'SuSIE-style: fixed-interval generator, a subgoal every 20 steps', 'generated',
           {'checkpoint': 'checkpoints/generator_fixed20'}, FIXED),
    Method('gt_subgoals', "ground-truth subgoals: the demo's keyframes, advanced by the evaluator",
           'keyframes', None, PROGRESS),
    Method('gt_final', "ground-truth final goal only: the demo's last frame", 'final'),
    Method('lcbc', 'language-conditioned policy (D-LCBC), no subgoals', 'language',
           policy={'checkpoint': 'checkpoints/policy_lcbc'}),
    Method('no_evaluator', 'TaKSIE without the progress evaluator: a new subgoal every 20 steps',
           'generated', {}, FIXED),
    Method('no_progress', 'TaKSIE without the progress encoder (empty history)', 'generated',
           {'progress': False}, GENERATED),
    Method('no_negative', 'TaKSIE without negative prompts', 'generated', {'negative_prompts': False},
           GENERATED),
)}


def method_graph(method: Method, camera: int, real_time_factor: float, overrides: dict | None = None) -> list[NodeSpec]:
    sim = {'use_sim_time': True}
    nodes = [NodeSpec('sim_bridge', 'taksie_sim_bridge', 'node',
                      {'camera_width': camera, 'camera_height': camera, 'real_time_factor': real_time_factor})]
    if method.generator is not None:
        nodes.append(NodeSpec('generator', 'taksie_generator', 'node', {**sim, **method.generator}))
    if method.evaluator is not None:
        nodes.append(NodeSpec('evaluator', 'taksie_evaluator', 'node', {**sim, **method.evaluator}))
    nodes.append(NodeSpec('policy', 'taksie_policy', 'node', {**sim, **method.policy}))
    apply_overrides(nodes, overrides or {}, strict=False)  # a method may lack the node named
    return nodes
