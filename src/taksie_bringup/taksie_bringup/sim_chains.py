"""`sim_check --chains N`: `evaluate`'s long-horizon chains (CALVIN's LH-MTLC) in one process.

The chain of each seed is the one `evaluate --chains N --chain-seed S` runs: the random scene of
the seed as the sim draws it (the arm at home, the hand open), the tasks `taksie_common.chains`
samples from it, one after the other without a reset, each for at most --steps control steps, the
first failure ending the chain. The subgoals are TaKSIE's own (`--goals generated`: the
generator's planner on each task's instruction, advanced by the progress evaluator), the policy
steps as the node does (`sim_check.control`). Deterministic, so a change to the policy or the
generator is judged on chains in minutes; the comparison itself runs through the node graph.
With `--goals operator` the scripted demonstrator (`taksie_demos.operator`, steady style) does
each task instead, planned from the scene as the task before left it, with Servo twists as its
teleop sends them: what a demonstrator completes of the same chains, the ceiling for a policy
trained on its demos.

Writes --out/chains.jsonl (one line per chain, the rows of `evaluate`'s chains.jsonl without the
graph's timing fields), --out/chains.md (success at 1..5 tasks in a row with 95 % intervals) and
--out/chains.png (success against chain position).
"""
from __future__ import annotations

import multiprocessing
import time
from pathlib import Path

import numpy as np

from taksie_common import chains, tasks
from taksie_common.contract import CONTROL_RATE
from taksie_demos.operator import Operator, Style
from taksie_demos.skills import Infeasible
from taksie_sim_bridge.core import CommandRejected

from .evaluation_report import chain_tables, plot_chains
from .methods import CHAIN_LENGTH
from .sim_check import (_WORKER, SETTLE_TICKS, Setup, _init_worker, control, generated_goals, operator_step,
                        renew_bridge)
from .sim_report import write_rows


def operate(s: Setup, task: str, seed: int) -> dict:
    """``task`` by the scripted demonstrator from the scene as it stands, for at most ``s.steps``
    control steps; it ends holding where the arm is, as a demonstrator lets go of the mouse."""
    bridge = s.bridge
    ticks = round(bridge.config.physics_rate / CONTROL_RATE)
    bridge.set_task(task)
    task_def, scene0 = tasks.get(task), bridge.scene_state()
    rng = np.random.default_rng(seed)
    try:
        op = Operator(task, scene0, rng, Style.sample(rng, 'steady'))
        if task_def.starts_holding:  # the lift before it put the block in the hand
            op.skip_prelude()
    except (Infeasible, ValueError):
        return {'task': task, 'category': task_def.category, 'success': False, 'steps': 0, 'progress': 0.0,
                'reflex': None, 'reason': 'the operator cannot plan it from this scene'}
    progress, t = 0.0, 0
    for t in range(1, s.steps + 1):
        try:
            if not operator_step(bridge, op, ticks):
                break
        except CommandRejected:  # a reflex stopped the arm
            break
        progress = max(progress, task_def.progress(scene0, bridge.scene_state()))
        if progress >= 1.0:
            break
    if not bridge.errors:
        bridge.command_pose(*bridge.tcp_pose(), 'base')
        for _ in range(ticks):
            bridge.step()
    return {'task': task, 'category': task_def.category, 'success': progress >= 1.0, 'steps': t,
            'progress': round(progress, 3), 'reflex': bridge.errors[0] if bridge.errors else None}


def run_chain(s: Setup, seed: int, length: int = CHAIN_LENGTH) -> dict:
    """The chain of ``seed`` on ``s`` (a setup with generated goals, or the operator's)."""
    scene = s.bridge.reset(seed=int(seed))
    chain = chains.sample_chain(chains.from_scene(scene), seed, length)
    if chain is None:
        return {'chain': seed, 'seed': seed, 'tasks': [], 'completed': 0, 'reason': 'no chain from this scene'}
    for _ in range(SETTLE_TICKS):
        s.bridge.step()
    subtasks = []
    for name in chain:
        subtasks.append(operate(s, name, seed) if s.goals == 'operator' else
                        control(s, name, generated_goals(s, tasks.get(name).instruction), s.steps))
        if not subtasks[-1]['success']:
            break
    completed = sum(r['success'] for r in subtasks)
    return {'chain': seed, 'seed': seed, 'tasks': chain, 'completed': completed,
            'success': completed == len(chain), 'subtasks': subtasks}


def record_chains(rows, total: int, out: Path, args, command: str, before=()) -> list:
    """Each chain's row written (chains.jsonl, after the rows ``before``) and printed as it
    comes, then chains.md and chains.png; the rows."""
    done = write_rows(rows, total, out / 'chains.jsonl',
                      lambda row: f'chain {row["seed"]}: {" > ".join(row["tasks"])}: {row["completed"]} done', before)
    valid = [r for r in done if r['tasks']]
    # the row is TaKSIE's (with the paper's row beside) unless another generator made the subgoals
    name = ('operator' if args.goals == 'operator' else
            'taksie' if Path(args.generator) == Path('checkpoints/generator') else Path(args.generator).name)
    text = '\n'.join([f'`{command}`', '', *chain_tables({name: valid}, args)]) + '\n' if valid else ''
    (out / 'chains.md').write_text(text)
    plot_chains({name: valid}, out / 'chains.png')
    print(text)
    return done


def _run_one(seed: int) -> dict:
    renew_bridge(_WORKER['setup'])
    started = time.monotonic()
    row = run_chain(_WORKER['setup'], seed)
    row['wall_s'] = round(time.monotonic() - started, 1)
    return row


def run(args, command: str, before: dict) -> None:
    """The chains of ``args`` (``--chains``, ``--chain-seed``) on ``--workers`` processes but those
    in ``before`` (an interrupted run's rows by seed)."""
    seeds = chains.chain_seeds(args.chains, args.chain_seed)
    todo = [s for s in seeds if s not in before]
    with multiprocessing.get_context('spawn').Pool(args.workers, initializer=_init_worker, initargs=(args,)) as pool:
        record_chains(pool.imap(_run_one, todo), len(seeds), args.out, args, command,
                      [before[s] for s in seeds if s in before])
