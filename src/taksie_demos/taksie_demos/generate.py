"""`ros2 run taksie_demos generate`: scripted demonstrations of every task, recorded as bags.

    ros2 run taksie_demos generate --out bags/sim --per-task 10 [--tasks open_drawer ...]
        [--workers 2] [--seed 0] [--storage sqlite3|mcap] [--size 96] [--wrist-size 96] [--style human|steady|scripted]
        [--dart 0.02] [--start near|far|home|chain]

Each worker process runs a whole graph on its own ROS domain: the sim bridge (fast mode), the
teleop node, the recorder and the scripted operator, talking over Fast DDS as on a real session.
Jobs are (task, index) pairs with a seed derived from (--seed, task, index), so a demo does not
depend on which worker ran it or in what order. Demos that fail their detector are discarded and
logged. Writes `manifest.json` (one entry per kept demo, plus the discarded ones) and
`manifest.md` (statistics) into --out. A run that is stopped resumes: rerun the same command and
the demos already made (a stopped run's workers' results in --out/.work, a finished run's
manifest) are not made again; a larger --per-task adds to a finished set.
"""

import argparse
import fcntl
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from taksie_common import tasks
from taksie_common.report import table

from .operator import STYLES
from taksie_common.tasks import episode_seed

from .operator_node import CONTROL_RATE
from .skills import START_KINDS

DOMAIN_BASE = 60  # the first ROS_DOMAIN_ID a worker may get; each worker gets its own free domain
DOMAIN_LIMIT = 101  # Fast DDS: domain ids up to 232 on Linux; the ports of 60..100 are free here
# teleop parameters for the scripted operator's device: it speaks m/s and rad/s, as a VR
# controller does, and streams at the operator's 15 Hz, so its stream counts as stale after
# three periods (0.2 s), not the SpaceMouse default's 0.1 s (1.5 periods)
VR_DEVICE = {'linear_scale': 1.0, 'angular_scale': 1.0, 'deadband': 0.0, 'input_timeout': 0.2}


def jobs_for(task_names: list, per_task: int, base_seed: int) -> list:
    return [{'task': t, 'index': i, 'seed': episode_seed(base_seed, t, i)}
            for i in range(per_task) for t in task_names]


def reserve_domains(count: int, lock_dir: Path = Path(tempfile.gettempdir())) -> list:
    """``count`` ROS domains no other `generate` on this machine holds: [(domain, open lock file)],
    each held (flock) until its file is closed. Two runs on one domain hear each other's operators,
    recorders and resets, and their bags mix."""
    held = []
    for domain in range(DOMAIN_BASE, DOMAIN_LIMIT):
        f = open(lock_dir / f'taksie-ros-domain-{domain}.lock', 'w')
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.close()
            continue
        held.append((domain, f))
        if len(held) == count:
            return held
    for _, f in held:
        f.close()
    raise RuntimeError(f'no {count} free ROS domains in {DOMAIN_BASE}..{DOMAIN_LIMIT - 1}: other generate runs hold them')


def run_worker(jobs: list, out: Path, storage: str, size: int, style: str, dart: float, results: Path,
               wrist: int = 96, start: str = 'near') -> None:
    """Inside a worker process: the graph, then each job in turn (results as JSON lines)."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter

    from taksie_sim_bridge.client import Driver
    from taksie_sim_bridge.node import SimBridgeNode

    from .operator_node import DemoClient, run_episode
    from .recorder import RecorderNode
    from .teleop import TeleopNode

    rclpy.init()
    sim_time = Parameter('use_sim_time', value=True)
    bridge = SimBridgeNode(parameter_overrides=[
        Parameter('real_time_factor', value=0.0), Parameter('camera_width', value=size),
        Parameter('camera_height', value=size), Parameter('twist_noise', value=dart),
        Parameter('wrist_camera', value=bool(wrist))] + ([Parameter('wrist_camera_width', value=wrist),
                                                          Parameter('wrist_camera_height', value=wrist)] if wrist else []))
    teleop = TeleopNode(parameter_overrides=[sim_time] + [
        Parameter(k, value=v) for k, v in VR_DEVICE.items()])
    recorder = RecorderNode(parameter_overrides=[
        sim_time, Parameter('out_dir', value=str(out)), Parameter('storage', value=storage)])
    client = DemoClient(parameter_overrides=[sim_time])
    executor = SingleThreadedExecutor()
    for node in (bridge, teleop, recorder, client):
        executor.add_node(node)
    driver = Driver(executor, client)
    with open(results, 'a') as log:
        for job in jobs:
            wall = time.monotonic()
            try:
                record = run_episode(driver, job['task'], job['seed'], style, start)
            except (TimeoutError, RuntimeError) as err:
                if not rclpy.ok():  # stopped (SIGINT, SIGTERM): the job is not done, a rerun makes it
                    break
                record = {'task': job['task'], 'seed': job['seed'], 'success': False, 'reason': str(err)}
            record.update(index=job['index'], wall_s=round(time.monotonic() - wall, 2), storage=storage)
            if record.get('bag'):
                record['bag'] = str(Path(record['bag']).relative_to(out))
            log.write(json.dumps(record) + '\n')
            log.flush()
            state = 'ok' if record['success'] else f'DISCARDED ({record.get("reason")})'
            print(f'{job["task"]} #{job["index"]} seed {job["seed"]}: {state}', flush=True)
    executor.shutdown()
    for node in (client, recorder, teleop, bridge):
        node.destroy_node()
    rclpy.try_shutdown()


def statistics(kept: list, discarded: list) -> str:
    steps = np.array([r['length'] for r in kept]) if kept else np.zeros(1)
    speeds = np.array([r['operator_speed'] for r in kept]) if kept else np.zeros(1)
    lines = [f'{len(kept)} demos kept, {len(discarded)} discarded; '
             f'bag length {steps.min()}..{steps.max()} steps at {CONTROL_RATE:.0f} Hz '
             f'(mean {steps.mean():.1f}, median {np.median(steps):.0f}); '
             f'operator speed {speeds.min():.2f}..{speeds.max():.2f}x (median {np.median(speeds):.2f})', '']
    cells = []
    for name in sorted({r['task'] for r in kept + discarded}):
        k = [r for r in kept if r['task'] == name]
        d = sum(1 for r in discarded if r['task'] == name)
        if k:
            s = [r['length'] for r in k]
            v = [r['operator_speed'] for r in k]
            cells.append([name, len(k), d, min(s), f'{np.mean(s):.1f}', max(s), f'{min(v):.2f}', f'{max(v):.2f}'])
        else:
            cells.append([name, 0, d] + ['-'] * 5)
    lines.append(table(['task', 'kept', 'discarded', 'length min', 'mean', 'max', 'speed min', 'max'], cells))
    return '\n'.join(lines)


def parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--out', type=Path, default=Path('bags/sim'))
    parser.add_argument('--per-task', type=int, default=10)
    parser.add_argument('--tasks', nargs='+', default=sorted(tasks.TASKS))
    parser.add_argument('--workers', type=int, default=2)
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--storage', choices=('sqlite3', 'mcap'), default='sqlite3')
    parser.add_argument('--size', type=int, default=96, help='camera width and height (px)')
    parser.add_argument('--wrist-size', type=int, default=96, metavar='PX',
                        help='hand camera width and height (px); 0: no hand camera in the bags')
    parser.add_argument('--style', choices=STYLES, default='human',
                        help="the scripted operator: 'human' (varied pace, pauses, tremor, detours), "
                             "'steady' (the same scenes and plans at one pace, none of that) or 'scripted' "
                             "(steady, with one plan per scene: the plan's free choices fixed)")
    parser.add_argument('--dart', type=float, default=0.0, metavar='M_PER_S',
                        help='DART: std of a smooth velocity the sim adds to the executed twists (the bridge\'s '
                             'twist_noise); the recorded commands, the labels, stay the operator\'s')
    parser.add_argument('--start', choices=START_KINDS, default='near',
                        help="where the arm starts: 'near' the task (as a previous task of a play session ended) "
                             "or 'far' (anywhere over the desk or, a quarter of them, at home: the demo shows "
                             "the approach) or 'home' (at home with the hand open, as a chain's first task "
                             "starts) or 'chain' (the random scene as the sim draws it, nothing arranged, the arm at "
                             "home: a chain's first task; a task whose precondition does not hold there is "
                             "skipped); the place tasks always start near, holding the block")
    parser.add_argument('--worker-jobs', type=Path, help=argparse.SUPPRESS)
    parser.add_argument('--worker-results', type=Path, help=argparse.SUPPRESS)
    return parser


def made_before(out: Path) -> list:
    """The records of demos an earlier run made: a stopped run's workers' results (--out/.work) and
    a finished run's manifest. Their (task, index) are not made again."""
    work = out / '.work'
    records = [json.loads(line) for f in sorted(work.glob('results*.jsonl')) for line in f.read_text().splitlines()
               if line]
    if (out / 'manifest.json').exists():
        manifest = json.loads((out / 'manifest.json').read_text())
        records += manifest['demos'] + manifest['discarded']
    unique = {}
    for r in records:
        unique.setdefault((r['task'], r['index']), r)
    return list(unique.values())


def remove_unfinished(out: Path, earlier: list) -> None:
    """Removes the bags of episodes in flight when a run stopped: the recorder never closed them."""
    recorded = {r['bag'] for r in earlier if r.get('bag')}
    for bag in sorted(b for b in out.iterdir() if b.is_dir() and not b.name.startswith('.')):
        if bag.name not in recorded:
            print(f'removing {bag}: an episode the stopped run did not finish', flush=True)
            shutil.rmtree(bag)


def start_workers(args, jobs: list, work: Path, domains: list) -> tuple[list, list]:
    """One `generate` worker process per reserved domain, each with every N-th job; (processes,
    their result files)."""
    run = len(list(work.glob('results*.jsonl')))  # this run's result files come after the earlier ones'
    procs, results = [], []
    for w in range(args.workers):
        share = jobs[w::args.workers]
        if not share:
            continue
        jobs_file, results_file = work / f'jobs{run + w}.json', work / f'results{run + w}.jsonl'
        jobs_file.write_text(json.dumps(share))
        results_file.write_text('')
        results.append(results_file)
        env = dict(os.environ, ROS_DOMAIN_ID=str(domains[w][0]), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
        procs.append(subprocess.Popen(
            [sys.executable, '-m', 'taksie_demos.generate', '--out', str(args.out),
             '--storage', args.storage, '--size', str(args.size), '--wrist-size', str(args.wrist_size),
             '--style', args.style, '--dart', str(args.dart), '--start', args.start,
             '--worker-jobs', str(jobs_file), '--worker-results', str(results_file)], env=env))
    return procs, results


def wait_for(procs: list) -> tuple[list, bool]:
    """The workers' exit codes, and whether this run was stopped. A SIGINT or SIGTERM to this
    process is passed on to every worker and awaited (each closes its recording and stops; the
    episode in flight is not done and a rerun makes it), so no worker outlives the run."""
    stopped = []

    def forward(signum, _frame):
        stopped.append(signum)
        for p in procs:
            if p.poll() is None:
                p.send_signal(signum)
    previous = {s: signal.signal(s, forward) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        return [p.wait() for p in procs], bool(stopped)
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


def write_manifest(args, records: list, made_now: int, wall: float) -> str:
    """--out/manifest.json (every demo kept and discarded) and manifest.md (the statistics)."""
    kept = sorted((r for r in records if r['success']), key=lambda r: (r['task'], r['index']))
    discarded = [r for r in records if not r['success']]
    manifest = {'seed': args.seed, 'per_task': args.per_task, 'style': args.style, 'dart': args.dart, 'start': args.start,
                'storage': args.storage, 'camera_size': args.size, 'wrist_camera_size': args.wrist_size,
                'wall_seconds': round(wall, 1), 'workers': args.workers, 'demos': kept, 'discarded': discarded}
    (args.out / 'manifest.json').write_text(json.dumps(manifest, indent=1) + '\n')
    stats = (f'{made_now / wall * 60:.1f} demos attempted per minute ({args.workers} workers, {wall:.0f} s)\n\n'
             + statistics(kept, discarded))
    (args.out / 'manifest.md').write_text(stats)
    return stats


def main(argv=None) -> None:
    ap = parser()
    args = ap.parse_args(argv)
    if args.worker_jobs:
        run_worker(json.loads(args.worker_jobs.read_text()), args.out, args.storage, args.size,
                   args.style, args.dart, args.worker_results, args.wrist_size, args.start)
        return
    for name in args.tasks:
        tasks.get(name)
    if args.per_task < 1 or args.workers < 1:
        ap.error('--per-task and --workers must be at least 1')
    if args.wrist_size and not 16 <= args.wrist_size <= 2048:
        ap.error('--wrist-size must be 0 or 16..2048 px')
    if not 0.0 <= args.dart <= 0.1:
        ap.error('--dart must lie in [0, 0.1] m/s')
    args.out.mkdir(parents=True, exist_ok=True)
    work = args.out / '.work'
    work.mkdir(exist_ok=True)
    earlier = made_before(args.out)
    done = {(r['task'], r['index']) for r in earlier}
    jobs = [j for j in jobs_for(args.tasks, args.per_task, args.seed) if (j['task'], j['index']) not in done]
    if done:
        print(f'resuming: {len(done)} demos made before, {len(jobs)} to go', flush=True)
        remove_unfinished(args.out, earlier)
    start = time.monotonic()
    domains = reserve_domains(args.workers)
    procs, results = start_workers(args, jobs, work, domains)
    codes, stopped = wait_for(procs)
    for _, lock in domains:
        lock.close()
    if stopped:
        sys.exit(f'stopped; rerun the command to finish the set ({work} keeps what was made)')
    made = [json.loads(line) for f in results for line in f.read_text().splitlines() if line]
    print(write_manifest(args, earlier + made, len(made), max(time.monotonic() - start, 1e-9)))
    if any(codes):
        sys.exit(f'a worker failed (exit codes {codes}); rerun the command to finish the set')
    for f in list(work.glob('jobs*.json')) + list(work.glob('results*.jsonl')):
        f.unlink()
    work.rmdir()


if __name__ == '__main__':
    main()
