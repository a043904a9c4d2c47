"""The scripted teleoperator: a person at a SpaceMouse and a gripper button, for every task the sim
detects. ROS-free; `operator_node.py` wraps it.

At 15 Hz the operator reads the TCP pose and the gripper width, as a person reads the scene, and
answers with what their hands do: a base-frame twist (m/s, rad/s), a gripper width command and the
dead-man button. It steers toward the waypoints `skills.plan` laid out from the start scene with a
closed-loop P-controller whose speed limit is the operator's pace (`Style.speed` times
`NOMINAL_SPEED`) modulated smoothly within the demonstration; on the way through free space it
wobbles a little, overshoots and corrects, stops now and then, sometimes letting go of the
dead-man. While touching or carrying something it moves steadily.

    rng = np.random.default_rng(seed)
    style = Style.sample(rng)
    start = arrange(task, random_scene, rng)   # None: this scene cannot be made to fit the task
    op = Operator(task, start, rng, style)     # reset the sim to `start` first
    while True:
        cmd = op.update(tcp_pos, tcp_quat, gripper_width, now)   # every 1/15 s
        ...                                    # set the task when op.phase becomes 'demo'
        if cmd.done: break

Whether the demonstration succeeded is for the task's detector to say, not the operator.
"""

import math
from dataclasses import dataclass, replace

import numpy as np

from taksie_common import geometry, tasks
from taksie_common.contract import CONTROL_RATE
from taksie_common.scene_state import SceneState

from . import skills

NOMINAL_SPEED = 0.1  # m/s of a person at pace 1 on a SpaceMouse
MAX_SPEED = 0.22  # m/s: the operator never asks for more (the arm's cap is 0.25)
MIN_SPEED = 0.02  # m/s: the slowest a person steers a move that has not arrived
NOMINAL_TURN = 0.8  # rad/s at pace 1 (turning varies less with pace than moving)
MAX_TURN = 0.95  # rad/s (the arm's cap is 1)
MAX_STEPS = 450  # control steps after which the operator gives up (30 s)
STALL_TIME = 0.4  # s without progress near a target in contact: it is as far as it goes
MAX_PAUSES = 3
PLAN_SEED = 0  # the plan's draws without plan variety (`arrange` checks feasibility with it, too)
# 'human': the variety above; 'steady': the same scene and plan at pace 1, no modulation, pauses,
# tremor or detours (a clean demonstrator, as scripted data sets are); 'scripted': steady, and the
# plan's free choices (hover points, heights, grasp offsets, approach yaws) fixed, so that the
# action is a function of the scene and the arm's state
STYLES = ('human', 'steady', 'scripted')


@dataclass(frozen=True)
class Style:
    """One demonstration's operator personality, drawn from a seed."""

    speed: float  # pace factor, log-uniform in [0.5, 2]
    gain: float  # 1/s: how hard they steer toward the target
    accel: float  # m/s^2 they speed up and slow down at most
    turn: float  # pace factor for rotations
    wobble: float  # log-amplitude of the smooth speed modulation within a demonstration
    wobble_hz: tuple  # two frequencies (Hz) of that modulation
    wobble_phase: tuple
    pause_rate: float  # pauses per second
    pause_len: tuple  # (shortest, longest) s
    let_go: float  # probability that a pause lets go of the dead-man
    jitter: float  # steering noise, as a fraction of the speed
    jitter_hz: tuple  # (3, 2): frequencies of the steering noise per axis
    jitter_phase: tuple  # (3, 2)
    overshoot: float  # probability of overshooting a free-space target and correcting
    overshoot_size: tuple  # (smallest, largest) m
    reaction: float  # s: longest extra wait at a gripper action
    plan_variety: bool = True  # False: the plan's free choices are the same for every demonstration

    @classmethod
    def sample(cls, rng: np.random.Generator, kind: str = 'human') -> 'Style':
        """A style of ``kind`` (:data:`STYLES`); both draw the same numbers from ``rng``, so the
        scene drawn after it is the same whichever kind it is."""
        if kind not in STYLES:
            raise ValueError(f'operator style {kind!r} is not one of {STYLES}')
        u = lambda lo, hi: float(rng.uniform(lo, hi))  # noqa: E731
        style = cls(speed=float(math.exp(rng.uniform(math.log(0.5), math.log(2.0)))),
                   gain=u(4.0, 6.0), accel=u(0.9, 1.6), turn=u(0.7, 1.3),
                   wobble=u(0.08, 0.35), wobble_hz=(u(0.1, 0.35), u(0.4, 0.9)),
                   wobble_phase=(u(0, 2 * math.pi), u(0, 2 * math.pi)),
                   pause_rate=u(0.0, 0.25), pause_len=(u(0.15, 0.3), u(0.4, 0.9)),
                   let_go=u(0.0, 0.6), jitter=u(0.0, 0.2),
                   jitter_hz=tuple(tuple(float(v) for v in rng.uniform(0.3, 1.5, 2)) for _ in range(3)),
                   jitter_phase=tuple(tuple(float(v) for v in rng.uniform(0, 2 * math.pi, 2))
                                      for _ in range(3)),
                   overshoot=u(0.0, 0.6), overshoot_size=(0.006, u(0.01, 0.025)),
                   reaction=u(0.0, 0.25))
        if kind in ('steady', 'scripted'):
            style = replace(style, speed=1.0, gain=5.0, accel=1.25, turn=1.0, wobble=0.0, pause_rate=0.0,
                            let_go=0.0, jitter=0.0, overshoot=0.0, reaction=0.0,
                            plan_variety=kind == 'steady')
        return style

    def pace(self, t: float) -> float:
        """The speed factor at `t` s into the demonstration: base pace, smoothly modulated."""
        (f1, f2), (p1, p2) = self.wobble_hz, self.wobble_phase
        s = 0.65 * math.sin(2 * math.pi * f1 * t + p1) + 0.35 * math.sin(2 * math.pi * f2 * t + p2)
        return self.speed * math.exp(self.wobble * s)

    def tremor(self, t: float) -> np.ndarray:
        """A smooth unit-scale steering error (3,) at `t`."""
        return np.array([sum(math.sin(2 * math.pi * f * t + p) for f, p in zip(fs, ps)) / 2
                         for fs, ps in zip(self.jitter_hz, self.jitter_phase)])


@dataclass(frozen=True)
class Command:
    linear: np.ndarray  # (3,) m/s, base frame
    angular: np.ndarray  # (3,) rad/s, base frame
    gripper: float  # width command, m
    enable: bool  # dead-man pressed; False = the human let go (the arm must not move)
    done: bool  # the demonstration is over

    def __eq__(self, other) -> bool:
        return (isinstance(other, Command) and np.array_equal(self.linear, other.linear)
                and np.array_equal(self.angular, other.angular) and self.gripper == other.gripper
                and self.enable == other.enable and self.done == other.done)


def arrange(task: str, state: SceneState, rng, start: str = 'near') -> SceneState | None:
    """A start scene for `task` made from `state` (a random scene): its precondition holds, the
    motion is feasible and the arm is near the task (``start='far'``: anywhere over the desk or at
    home; ``'chain'``: `state` as drawn, the arm at home, :func:`skills.arrange_scene`); None if it
    cannot be arranged or, for a chain start, the task's precondition does not hold.

    For the place tasks the precondition (a block in the hand) holds once the operator's prelude
    has grasped one: the scene has a free block on the desk top for it (and the drawer open).
    """
    task_def = tasks.get(task)
    skills.check_start(start)  # before the try: a wrong kind is an error, not an infeasible scene
    try:
        out = skills.arrange_scene(task, state, rng, start)
        if task == 'place_in_drawer':
            ok = out.drawer >= tasks.DRAWER_MOVE
        else:  # a `chain` start keeps the drawn scene, where the task may make no sense
            ok = task_def.starts_holding or task_def.precondition(out)
        if ok:
            skills.plan(task, out, np.random.default_rng(PLAN_SEED))  # can it be planned at all?
    except (skills.Infeasible, ValueError):
        return None
    return out if ok else None


class Operator:
    """Plays the human for one demonstration of `task` from the scene `start`."""

    def __init__(self, task: str, start: SceneState, rng, style: Style):
        tasks.get(task)
        self.task = task
        self.style = style
        plan_rng = rng if style.plan_variety else np.random.default_rng(PLAN_SEED)
        self.waypoints = self._vary(skills.plan(task, start, plan_rng), rng)
        self.pauses = self._pause_times(rng)
        self.index = 0
        self.steps = 0  # control steps so far
        self.demo_steps = 0  # of them, in the demonstration proper
        self.pause_count = 0
        self._t0 = None
        self._v = np.zeros(3)
        self._w = np.zeros(3)
        self._pause_until = None
        self._pause_let_go = False
        self._gripper = self.waypoints[0].gripper
        self._begin_waypoint()

    # --- state ---------------------------------------------------------------------------------

    @property
    def phase(self) -> str:
        """'prelude' while it does unrecorded set-up, then 'demo'."""
        return 'prelude' if not self.done and self.waypoints[self.index].prelude else 'demo'

    @property
    def done(self) -> bool:
        return self.index >= len(self.waypoints)

    @property
    def waypoint(self) -> skills.Waypoint | None:
        return None if self.done else self.waypoints[self.index]

    def skip_prelude(self) -> None:
        """Start at the demonstration proper: its set-up holds already (a place task in a chain,
        right after the lift that put the block in the hand)."""
        while self.phase == 'prelude':
            self._advance()

    # --- planning variety ----------------------------------------------------------------------

    def _vary(self, plan: list, rng) -> list:
        """Overshoot-and-correct detours before free-space targets; human reaction times."""
        st = self.style
        out = []
        for wp in plan:
            if wp.wait_gripper:  # a quick operator is quick to decide, too
                quick = min(max(st.speed, 0.7), 1.5)
                wp = replace(wp, dwell=(wp.dwell + float(rng.uniform(0.0, st.reaction))) / quick)
            if wp.free and rng.random() < st.overshoot:
                a = float(rng.uniform(-math.pi, math.pi))
                r = float(rng.uniform(*st.overshoot_size))
                off = np.array([r * math.cos(a), r * math.sin(a), float(rng.uniform(0.0, 0.6 * r))])
                out.append(replace(wp, pos=wp.pos + off, tol=0.012, label=wp.label + ' (overshoot)'))
            out.append(wp)
        return out

    def _pause_times(self, rng) -> list:
        """(time into the demonstration, duration, lets go) of the pauses this operator takes."""
        st = self.style
        pauses, t = [], 0.0
        while st.pause_rate > 0 and len(pauses) < MAX_PAUSES:
            t += float(rng.exponential(1.0 / st.pause_rate))
            if t > MAX_STEPS / CONTROL_RATE:
                break
            pauses.append((t, float(rng.uniform(*st.pause_len)), bool(rng.random() < st.let_go)))
        return pauses

    # --- the control step ----------------------------------------------------------------------

    def _begin_waypoint(self) -> None:
        self._wp_t0 = None
        self._reached_at = None
        self._best = math.inf
        self._best_t = None
        self._widths = []
        self._timeout = None

    def _advance(self) -> None:
        self.index += 1
        self._begin_waypoint()

    def _command(self, enable: bool = True) -> Command:
        lin, ang = (self._v.copy(), self._w.copy()) if enable else (np.zeros(3), np.zeros(3))
        return Command(lin, ang, float(self._gripper), enable, False)

    def _finished(self) -> Command:
        self._v, self._w = np.zeros(3), np.zeros(3)
        return Command(np.zeros(3), np.zeros(3), float(self._gripper), False, True)

    def update(self, tcp_pos, tcp_quat, gripper_width: float, now: float) -> Command:
        """The device state for this control step, from the TCP pose and gripper width now."""
        if self.done:
            return self._finished()
        if self._t0 is None:
            self._t0 = now
        self.steps += 1
        if self.phase == 'demo':
            self.demo_steps += 1
        if self.steps > MAX_STEPS:
            self.index = len(self.waypoints)
            return self._finished()
        # The operator's own clock: seconds since its first step, rounded to the microsecond, so
        # that a demonstration does not depend on the absolute time it starts at.
        t = round(now - self._t0, 6)
        return self._step(np.asarray(tcp_pos, dtype=float), np.asarray(tcp_quat, dtype=float),
                          float(gripper_width), t)

    def _step(self, pos: np.ndarray, quat: np.ndarray, gripper_width: float, t: float) -> Command:
        st = self.style
        wp = self.waypoints[self.index]
        self._gripper = wp.gripper
        err = wp.pos - pos
        dist = float(np.linalg.norm(err))
        rot = geometry.rotation_between(quat, skills.tcp_quat(wp.yaw))
        angle = float(np.linalg.norm(rot))
        if self._wp_t0 is None:
            self._wp_t0 = t
            pace = max(st.speed * wp.speed, 0.2) * NOMINAL_SPEED
            self._timeout = 3.0 + 2.5 * dist / pace + 2.0 * angle / NOMINAL_TURN

        # Arrived? Within tolerance, or (touching something) as far as it will go, or given up.
        if dist < self._best - 0.001:
            self._best, self._best_t = dist, t
        stalled = (not wp.free and dist < 0.025 and self._best_t is not None
                   and t - self._best_t > STALL_TIME and angle < 0.3)
        arrived = (dist <= wp.tol and angle <= wp.yaw_tol) or stalled or t - self._wp_t0 > self._timeout
        if arrived and self._reached_at is None:
            self._reached_at = t
        if self._reached_at is not None:
            self._widths.append(gripper_width)
            held = t - self._reached_at
            settled = len(self._widths) >= 2 and abs(self._widths[-1] - self._widths[-2]) < 4e-4
            waited = held >= wp.dwell and held >= (0.1 if wp.wait_gripper else 0.0)
            if waited and (settled or not wp.wait_gripper or held > 2.0):
                was_prelude = wp.prelude
                self._advance()
                if self.done:
                    return self._finished()
                if was_prelude and not self.waypoints[self.index].prelude:
                    self._v, self._w = np.zeros(3), np.zeros(3)  # hold still as the demo starts
                    return self._command()
                return self._step(pos, quat, gripper_width, t)

        # A pause: zero twist, or the hand off the dead-man. Only in free space.
        if self._pause_until is not None:
            if t < self._pause_until:
                return self._hold(self._pause_let_go)
            self._pause_until = None
        if wp.free and self._reached_at is None and self.pause_count < len(self.pauses) \
                and t >= self.pauses[self.pause_count][0] and dist > 2 * wp.tol:
            _, length, let_go = self.pauses[self.pause_count]
            self.pause_count += 1
            self._pause_until, self._pause_let_go = t + length, let_go
            return self._hold(let_go)

        self._steer(wp, err, dist, rot, t, stalled, 1.0 / CONTROL_RATE)
        return self._command()

    def _hold(self, let_go: bool) -> Command:
        if let_go:
            self._v, self._w = np.zeros(3), np.zeros(3)
            return self._command(enable=False)
        self._ramp(np.zeros(3), np.zeros(3), 1.0 / CONTROL_RATE)
        return self._command()

    def _steer(self, wp, err, dist, rot, t, stalled, dt) -> None:
        st = self.style
        if stalled or self._reached_at is not None and not wp.free and dist <= wp.tol:
            v_des = np.zeros(3) if stalled else err * st.gain
        else:
            # Careful moves (a cap) are careful at any pace, but faster for a fast operator.
            limit = min(NOMINAL_SPEED * st.pace(t) * wp.speed,
                        wp.cap * min(max(st.pace(t), 0.6), 1.8), MAX_SPEED)
            v_des = err * st.gain
            n = float(np.linalg.norm(v_des))
            if n > limit:
                v_des *= limit / n
            elif dist > wp.tol and n < MIN_SPEED:
                v_des *= MIN_SPEED / max(n, 1e-9)
            if wp.free and dist > 3 * wp.tol:
                v_des = v_des + st.jitter * float(np.linalg.norm(v_des)) * st.tremor(t)
                n = float(np.linalg.norm(v_des))
                if n > limit:
                    v_des *= limit / n
        turn_limit = min(NOMINAL_TURN * st.turn * math.sqrt(st.pace(t)), MAX_TURN)
        w_des = rot * 4.0
        n = float(np.linalg.norm(w_des))
        if n > turn_limit:
            w_des *= turn_limit / n
        self._ramp(v_des, w_des, dt)

    def _ramp(self, v_des: np.ndarray, w_des: np.ndarray, dt: float) -> None:
        """The hand's speed changes smoothly: at most `accel` m/s^2 (and 6 rad/s^2)."""
        dv = v_des - self._v
        n = float(np.linalg.norm(dv))
        a = self.style.accel * dt
        self._v = self._v + (dv if n <= a else dv * (a / n))
        dw = w_des - self._w
        n = float(np.linalg.norm(dw))
        self._w = self._w + (dw if n <= 6.0 * dt else dw * (6.0 * dt / n))
