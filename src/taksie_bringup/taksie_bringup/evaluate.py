"""`ros2 run taksie_bringup evaluate`: closed-loop rollouts of TaKSIE and its baselines over ROS.

    evaluate --demos bags/eval --methods taksie,gt_subgoals,gt_final --out out/eval
    evaluate --methods taksie,lcbc --per-task 1 --chains 20 --workers 2

Every rollout starts from the scene of one evaluation demo (its task and seed, arranged exactly as
the scripted operator arranged it) and runs up to --steps control steps (15 Hz, sim time); success
is the bridge's task detector. Each method runs its own graph of separate processes (the runner's
`Graph`): the sim bridge and the method's nodes. This process is the experimenter: it resets the
scene, starts the task, sends the command, releases the e-stop for the rollout and engages it after.
For ground-truth goal methods it also answers the evaluator's requests with the demo's own keyframes
(the released rule on M) or shows the demo's final frame.

A chain (`--chains N`, CALVIN's LH-MTLC) starts from the random scene of its seed, samples 5 tasks
from it (`taksie_common.chains`: preconditions hold in sequence, categories distinct), and runs
them one after the other without a reset; the first failure ends it. Chains need no demo, so the
ground-truth goal methods skip them.

Results go to --out/<method>/results.jsonl (single tasks) and chains.jsonl, one line per rollout or
chain; a rerun skips what is already there, except rollouts flagged as invalid (the policy's
commands below 90 % of 15 Hz: `validity`), which run again up to 3 tries; the report counts each
rollout's last try and says how many were rerun. `--workers N` runs N graphs at once, each on its own ROS
domain and with every N-th rollout. --out/report.md holds the tables (the paper's numbers beside),
chains.png the success against chain position, comparison.json the per-method summary. `--record` also writes each rollout as a bag (camera, subgoals, commands,
progress) and a filmstrip.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import rclpy
import torch
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter

from taksie_common import contract as c
from taksie_common import tasks
from taksie_common.chains import chain_seeds
from taksie_common.report import read_rows
from taksie_learning import episodes, representation, subgoals
from taksie_sim_bridge.client import Driver

from .evaluation_report import comparison, plot_chains, report
from .experimenter import Chain, Experimenter, Rollout, RolloutRecorder, run_chain, run_rollout
from .filmstrip import filmstrip
from .methods import CHAIN_GOALS, CHAIN_LENGTH, METHODS, Method, method_graph
from .runner import Graph, GraphError, parse_set
from .validity import flags, last_tries, needs_rerun, tries_by_key


def row_key(row: dict) -> str:
    return f'chain/{row["chain"]}' if 'chain' in row else f'{row["task"]}/{row["seed"]}'


def evaluate_method(method: Method, units: list, demos: dict, encoder, args) -> None:
    """Runs the rollouts and chains of ``units`` not yet in ``--out/<method>``'s results."""
    out = args.out / method.name
    out.mkdir(parents=True, exist_ok=True)
    paths = {Rollout: out / 'results.jsonl', Chain: out / 'chains.jsonl'}
    tries = tries_by_key([r for path in paths.values() for r in read_rows(path)], row_key)
    todo = [u for u in units if u.key not in tries or needs_rerun(tries[u.key])]
    if not todo:
        return
    log = open(out / f'graph{args.shard[0] if args.shard else ""}.log', 'a')
    graph = Graph(method_graph(method, args.camera, args.real_time_factor, args.overrides), domain=args.domain,
                  out=log)
    graph.start()
    ex = Experimenter(parameter_overrides=[Parameter('use_sim_time', value=True)])
    if args.record:
        ex.recorder = RolloutRecorder(ex)
    executor = SingleThreadedExecutor()
    executor.add_node(ex)
    driver = Driver(executor, ex)
    try:
        driver.until(lambda: ex.scene is not None, 'the sim bridge to come up', timeout=180.0)
        driver.until(lambda: ex.pub_estop.get_subscription_count() > 0
                     and (method.generator is None or ex.count_publishers(c.SUBGOAL_INFO.topic) > 1)
                     and (method.evaluator is None or ex.count_publishers(c.SUBGOAL_REQUEST.topic) > 0),
                     f'the {method.name} nodes to come up', timeout=180.0)
        for i, unit in enumerate(todo):
            died = graph.exited()
            if died:
                raise RuntimeError(f'node {died[0]} died (code {died[1]}); see {log.name}')
            chain = isinstance(unit, Chain)
            name = f'chain_{unit.seed}' if chain else f'{unit.task}_{unit.seed}'
            record = out / 'rollouts' / name if args.record else None
            started = time.monotonic()
            if chain:
                result = run_chain(driver, ex, method, unit.seed, unit.length, args.steps, record)
                title = f'{method.name}: chain {" > ".join(result["tasks"])}, {result["completed"]} done'
                verdict = f'{result["completed"]}/{len(result["tasks"])} of the chain'
            else:
                result = run_rollout(driver, ex, method, unit, demos[unit.demo], encoder, args.steps, record,
                                     (args.keyframe_rule, args.interval))
                title = (f'{method.name}: "{tasks.get(unit.task).instruction}" seed {unit.seed}, '
                         f'{"success" if result["success"] else "failure"}')
                verdict = f'{"success" if result["success"] else "failure"} in {result.get("steps")} steps'
            result.update(method=method.name, wall_s=round(time.monotonic() - started, 1), invalid=flags(result))
            if record is not None and record.exists():
                result['filmstrip'] = str(filmstrip(record, out / 'filmstrips' / f'{name}.png',
                                                    title=f'{title} (top: camera, bottom: subgoal in force)'))
            with paths[type(unit)].open('a') as f:
                f.write(json.dumps(result) + '\n')
            print(f'{method.name} {i + 1}/{len(todo)} {name}: {verdict}'
                  f'{" (reflex: " + result["reflex"] + ")" if result.get("reflex") else ""} '
                  f'({result["wall_s"]} s){" INVALID: " + "; ".join(result["invalid"]) if result["invalid"] else ""}',
                  flush=True)
    finally:
        try:
            if ex.context.ok():  # rclpy's own SIGINT / SIGTERM handler may have shut it down first
                ex.estop(True)
            executor.shutdown()
            ex.destroy_node()
        finally:
            graph.stop()
            log.close()


def parse_shard(text: str) -> tuple[int, int]:
    try:
        k, n = (int(v) for v in text.split('/'))
    except ValueError:
        raise argparse.ArgumentTypeError(f'--shard {text!r}: expected K/N, e.g. 0/2') from None
    if not 0 <= k < n:
        raise argparse.ArgumentTypeError(f'--shard {text!r}: need 0 <= K < N')
    return k, n


def run_workers(argv: list[str], workers: int, domain: int) -> int:
    """This command again as ``workers`` processes, each a shard of the work on its own domain."""
    procs = [subprocess.Popen([sys.executable, '-m', 'taksie_bringup.evaluate', *argv, '--workers', '1',
                               '--shard', f'{k}/{workers}', '--domain', str(domain + k), '--no-report'])
             for k in range(workers)]
    try:
        codes = [proc.wait() for proc in procs]
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.terminate()
                proc.wait()
    return max(codes)


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--demos', type=Path, default=Path('bags/eval'),
                    help='evaluation demos (not trained on): each gives one rollout its scene and goals')
    ap.add_argument('--methods', default='taksie,gt_subgoals,gt_final',
                    help=f'comma-separated, from: {", ".join(METHODS)}; or all')
    ap.add_argument('--tasks', default='', help='comma-separated task names (default: every task in --demos)')
    ap.add_argument('--per-task', type=int, default=0, help='rollouts per task (0: every demo)')
    ap.add_argument('--no-single', action='store_true', help='chains only: no single-task rollouts')
    ap.add_argument('--chains', type=int, default=0,
                    help=f'chains of {CHAIN_LENGTH} tasks per method (methods with generated or language goals)')
    ap.add_argument('--chain-seed', type=int, default=0, help='seed of the chains\' scenes and tasks')
    ap.add_argument('--steps', type=int, default=360, help='control steps per task')
    ap.add_argument('--encoder', type=Path, default=Path('checkpoints/representation'))
    ap.add_argument('--keyframe-rule', choices=subgoals.RULES, default=subgoals.GROUND_TRUTH_RULE,
                    help='how gt_subgoals picks a demo\'s keyframes (select_subgoals --rule)')
    ap.add_argument('--interval', type=int, default=16, help='fixed keyframe rule: frames between keyframes')
    ap.add_argument('--camera', type=int, default=96, help='camera size (px), as the demos')
    ap.add_argument('--real-time-factor', type=float, default=1.0)
    ap.add_argument('--domain', type=int, default=None)
    ap.add_argument('--workers', type=int, default=1,
                    help='parallel graphs, each on its own ROS domain (from --domain, default 40)')
    ap.add_argument('--shard', type=parse_shard, default=None, metavar='K/N',
                    help='run only every N-th rollout and chain, from the K-th (what --workers uses)')
    ap.add_argument('--no-report', action='store_true', help=argparse.SUPPRESS)
    ap.add_argument('--record', action='store_true', help='write each rollout as a bag')
    ap.add_argument('--set', action='append', default=[], metavar='NODE.PARAM=VALUE',
                    help='override a node parameter in every method graph, e.g. policy.command_mode=twist')
    ap.add_argument('--out', type=Path, default=Path('out/eval'))
    return ap


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    ap = parser()
    args = ap.parse_args(argv)
    try:
        args.overrides = parse_set(args.set)
    except GraphError as err:
        ap.exit(2, f'evaluate: error: {err}\n')
    if args.interval < 1:
        ap.exit(2, 'evaluate: error: --interval must be at least 1\n')
    names = list(METHODS) if args.methods == 'all' else [m for m in args.methods.split(',') if m]
    bad = [m for m in names if m not in METHODS]
    if bad:
        ap.exit(2, f'evaluate: error: unknown methods {bad} (known: {", ".join(METHODS)})\n')
    if args.workers < 1 or args.chains < 0 or args.per_task < 0:
        ap.exit(2, 'evaluate: error: --workers must be >= 1, --chains and --per-task >= 0\n')
    # the encoder picks each demo's keyframes between rollouts; a second torch thread would spin
    # beside the graph's nodes on a 2-core machine
    torch.set_num_threads(1)
    try:
        encoder = representation.load_encoder(args.encoder)
        eps = [] if args.no_single else episodes.load_all(args.demos, log=lambda m: print(m, file=sys.stderr))
    except (episodes.EpisodeError, ValueError, OSError) as err:
        ap.exit(1, f'evaluate: error: {err}\n')
    wanted = set(args.tasks.split(',')) - {''}
    unknown = sorted(wanted - set(tasks.TASKS))
    if unknown:
        ap.exit(2, f'evaluate: error: unknown tasks {unknown}\n')
    rollouts, demos, per_task = single_rollouts(eps, wanted, args.per_task)
    chains_todo = [Chain(seed, CHAIN_LENGTH) for seed in chain_seeds(args.chains, args.chain_seed)]
    if not rollouts and not chains_todo:
        ap.exit(1, f'evaluate: error: no demo under {args.demos} with task and seed metadata matches, '
                   'and no --chains\n')
    print(f'evaluate: {len(rollouts)} rollouts over {len(per_task)} tasks and {len(chains_todo)} chains, '
          f'methods {", ".join(names)}', flush=True)
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))  # stop the graphs (or workers) on the way out
    if args.workers > 1:
        code = run_workers(argv, args.workers, 40 if args.domain is None else args.domain)
        if code:
            return code
    else:
        if args.domain is not None:  # this process joins the graphs' domain
            os.environ['ROS_DOMAIN_ID'] = str(args.domain)
        rclpy.init()
        try:
            for name in names:
                method = METHODS[name]
                units = rollouts + (chains_todo if method.goals in CHAIN_GOALS else [])
                if args.shard:
                    units = units[args.shard[0]::args.shard[1]]
                evaluate_method(method, units, demos, encoder, args)
        finally:
            rclpy.try_shutdown()
    if not args.no_report:
        print(write_report(args, names, argv))
    return 0


def single_rollouts(eps: list, wanted: set, per_task: int) -> tuple[list, dict, dict]:
    """(rollouts, demos by name, rollouts per task): each task's first ``per_task`` demos by name
    (0: all) among ``wanted`` tasks (empty: all)."""
    rollouts, demos, counts = [], {}, {}
    for ep in sorted(eps, key=lambda e: e.name):
        task, seed = ep.metadata.get('task'), ep.metadata.get('seed')
        if task is None or seed is None or (wanted and task not in wanted):
            continue
        if per_task and counts.get(task, 0) >= per_task:
            continue
        counts[task] = counts.get(task, 0) + 1
        rollouts.append(Rollout(task, int(seed), ep.name))
        demos[ep.name] = ep
    return rollouts, demos, counts


def write_report(args, names: list, argv: list) -> str:
    """--out/report.md (the tables, the chain plot, the command), report.json (every row) and
    comparison.json (per method: successes, rollouts, chains and chain success) from the results."""
    results, chain_results, reruns = {}, {}, {}
    for n in names:
        results[n], single = last_tries(read_rows(args.out / n / 'results.jsonl'), row_key)
        chain_results[n], chained = last_tries(read_rows(args.out / n / 'chains.jsonl'), row_key)
        reruns[n] = single + chained
    text = report(results, args, chain_results, reruns)
    figure = plot_chains(chain_results, args.out / 'chains.png')
    if figure is not None:
        text += f'\n![success against chain position]({figure.name})\n'
    text += f'\nMade by: `evaluate {" ".join(argv)}`\n'
    (args.out / 'report.md').write_text(text)
    (args.out / 'report.json').write_text(json.dumps({'single': results, 'chains': chain_results}, indent=1) + '\n')
    summary = comparison(results, chain_results, f'tools/ros2run taksie_bringup evaluate {" ".join(argv)}')
    (args.out / 'comparison.json').write_text(json.dumps(summary, indent=1) + '\n')
    return text


if __name__ == '__main__':
    sys.exit(main())
