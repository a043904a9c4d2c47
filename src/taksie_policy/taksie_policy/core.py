"""The policy's run-time loop, ROS-free: chunk averaging and the safety filter.

Every control step the model predicts a chunk of `C` actions for steps t .. t+C-1; the action
executed at t is the mean of every buffered prediction for t (up to C), the gripper its sign
(docs/algorithm.md). The safety filter turns that action into a pose target the arm may take:
non-finite or absurd actions are refused (the caller holds), the step is capped in translation
and rotation, and the target is kept inside the workspace box.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np
import torch

from taksie_common import geometry
from taksie_learning.images import resize_frames

from .data import MOTION_STATE_DIM, robot_state, tcp_motion
from .model import DiffusionPolicy, images_to_input, inference_scheduler

# m: a measured width above this is an open gripper; the fingers open to 0.08 and close on a
# 0.045 m block, so a block in the hand reads closed
OPEN_STATE_WIDTH = 0.06


class ChunkBuffer:
    """Predictions of overlapping chunks; :meth:`action` averages those that cover a step.

    The gripper changes state only when the averaged command crosses ``gripper_hysteresis`` the
    other way (sampled gripper values scatter around 0 mid-motion; the sign alone chattered open /
    closed from one step to the next in the sim).
    """

    def __init__(self, chunk: int, gripper_hysteresis: float = 0.5) -> None:
        self.chunk = chunk
        self.hysteresis = gripper_hysteresis
        self._chunks: deque = deque(maxlen=chunk)  # (first step, (C, 7) actions)
        self._gripper = 1.0  # open until told otherwise

    def clear(self, gripper: float | None = None) -> None:
        """Forget the predictions; ``gripper`` (+1 open, -1 closed) restarts the hysteresis from
        the gripper's actual state (a new rollout, or a block already in the hand)."""
        self._chunks.clear()
        if gripper is not None:
            self._gripper = 1.0 if gripper >= 0 else -1.0

    def add(self, step: int, actions: np.ndarray) -> None:
        actions = np.asarray(actions, np.float64)
        if actions.shape != (self.chunk, 7):
            raise ValueError(f'a chunk is ({self.chunk}, 7), got {actions.shape}')
        self._chunks.append((int(step), actions))

    def action(self, step: int) -> np.ndarray | None:
        """Mean of the buffered predictions for ``step`` (gripper: sign of the mean), or None."""
        hits = [a[step - s] for s, a in self._chunks if 0 <= step - s < self.chunk]
        if not hits:
            return None
        mean = np.mean(hits, axis=0)
        if mean[6] * self._gripper < 0 and abs(mean[6]) >= self.hysteresis:
            self._gripper = -self._gripper
        mean[6] = self._gripper
        return mean


@dataclass(frozen=True)
class SafetyConfig:
    # Demos move at most 0.014 m and 0.069 rad per 15 Hz step (p99 0.011 m, 0.063 rad).
    max_step: float = 0.015  # m per control step (0.225 m/s at 15 Hz; the bridge caps 0.25 m/s)
    max_rotation: float = 0.06  # rad per control step (0.9 rad/s at 15 Hz; the bridge caps 1.0)
    absurd_step: float = 0.1  # m: an action this large is a model failure, never clamped into motion
    # The desk's reach in the base frame: demos span x 0.20..0.72, y -0.47..0.52, z -0.13..0.21 m
    # from near starts and up to z 0.49 from home (fr3.HOME's TCP, where every chain starts).
    workspace_min: tuple[float, float, float] = (0.15, -0.6, -0.16)
    workspace_max: tuple[float, float, float] = (0.8, 0.6, 0.55)
    # Applied to the previous target (not the measured pose), a target may lead the measured pose
    # by at most this much: against an obstacle it stops, and the contact force with it.
    max_lead: float = 0.03  # m
    max_lead_rotation: float = 0.15  # rad

    def __post_init__(self) -> None:
        if not 0 < self.max_step < self.absurd_step:
            raise ValueError(f'max_step: need 0 < max_step < absurd_step, got {self.max_step}, {self.absurd_step}')
        if not 0 < self.max_rotation <= np.pi:
            raise ValueError(f'max_rotation: must lie in (0, pi], got {self.max_rotation}')
        lo, hi = np.asarray(self.workspace_min), np.asarray(self.workspace_max)
        if lo.shape != (3,) or hi.shape != (3,) or not np.all(lo < hi):
            raise ValueError(f'workspace: need three mins below three maxes, got {self.workspace_min}, '
                             f'{self.workspace_max}')


class UnsafeAction(ValueError):
    """The model produced an action the arm must not get (non-finite or absurd)."""


def safe_target(action: np.ndarray, pos: np.ndarray, quat: np.ndarray, cfg: SafetyConfig,
                reference: tuple | None = None) -> tuple:
    """(target position, target quaternion, gripper +-1, clamped?) from a pose-change action
    applied to the measured pose (``pos``, ``quat``), or to ``reference`` (the previous target,
    position and quaternion) with the lead over the measured pose capped; raises
    :class:`UnsafeAction`."""
    action = np.asarray(action, np.float64)
    if action.shape != (7,) or not np.all(np.isfinite(action)):
        raise UnsafeAction(f'action is not 7 finite numbers: {action}')
    dpos, drot = action[:3], action[3:6]
    if np.linalg.norm(dpos) > cfg.absurd_step or np.linalg.norm(drot) > np.pi:
        raise UnsafeAction(f'action moves {np.linalg.norm(dpos):.3f} m / {np.linalg.norm(drot):.3f} rad '
                           f'in one step')
    clamped = False
    n = np.linalg.norm(dpos)
    if n > cfg.max_step:
        dpos, clamped = dpos * (cfg.max_step / n), True
    angle = np.linalg.norm(drot)
    if angle > cfg.max_rotation:
        drot, clamped = drot * (cfg.max_rotation / angle), True
    base_pos, base_quat = (pos, quat) if reference is None else reference
    target = base_pos + dpos
    q = geometry.normalize(geometry.mul(geometry.from_rotvec(drot), base_quat))
    boxed = np.clip(target, cfg.workspace_min, cfg.workspace_max)
    clamped |= bool(np.any(boxed != target))
    target = boxed
    # The lead is capped after the box, so an arm outside the box walks back into it instead of
    # being sent the box's nearest point however far away that is.
    lead = target - pos
    most = cfg.max_step if reference is None else cfg.max_lead
    if np.linalg.norm(lead) > most:
        target, clamped = pos + lead * (most / np.linalg.norm(lead)), True
    if reference is not None:
        turn = geometry.rotation_between(quat, q)
        if np.linalg.norm(turn) > cfg.max_lead_rotation:
            q = geometry.normalize(geometry.mul(geometry.from_rotvec(turn * (cfg.max_lead_rotation / np.linalg.norm(turn))), quat))
            clamped = True
    return target, q, (1.0 if action[6] >= 0 else -1.0), clamped


EXECUTIONS = ('average', 'latest', 'open_loop')
# Whole chunks open-loop: 12 of 34 held-out tasks against 5 of 34 averaged (README, "why it failed").
EXECUTION = 'open_loop'


class ChunkExecutor:
    """How predicted chunks become one action per control step.

    ``average`` predicts a chunk every step and executes the mean of every buffered prediction for
    the step; ``latest`` executes the newest chunk's first action; ``open_loop`` (the default)
    predicts a chunk and executes its first ``horizon`` actions before predicting again (Diffusion
    Policy's receding horizon: temporally consistent motion from one sample). The gripper goes through
    :class:`ChunkBuffer`'s hysteresis in every mode.
    """

    def __init__(self, chunk: int, execution: str = EXECUTION, horizon: int | None = None) -> None:
        if execution not in EXECUTIONS:
            raise ValueError(f'execution: {execution!r} is not one of {EXECUTIONS}')
        self.horizon = chunk if horizon is None else horizon
        if not 1 <= self.horizon <= chunk:
            raise ValueError(f'horizon: must lie in [1, {chunk}] (the chunk), got {self.horizon}')
        self.execution = execution
        self.buffer = ChunkBuffer(chunk if execution == 'average' else 1)
        self.step = 0
        self._plan: list = []  # open_loop: the actions still to execute

    def reset(self, gripper: float | None = None) -> None:
        """Forget the predictions; ``gripper`` (+1 open, -1 closed) is the gripper's state now."""
        self.buffer.clear(gripper)
        self._plan = []

    def next(self, predict) -> np.ndarray:
        """The action ``(7,)`` for this step; ``predict()`` gives a new chunk ``(C, 7)`` when one
        is needed. Advances the step counter."""
        if self.execution == 'open_loop':
            if not self._plan:
                self._plan = list(predict()[:self.horizon])
            actions = self._plan.pop(0)[None]
        elif self.execution == 'latest':
            actions = predict()[:1]
        else:
            actions = predict()
        self.buffer.add(self.step, actions)
        action = self.buffer.action(self.step)
        self.step += 1
        return action


GRIPPER_SAMPLES = 1  # measured: the mean of 8 did not raise the success rate (docs/policy_rounds.md, fourth round)
# 'fresh': every prediction starts from new noise; 'fixed': one starting noise per rollout (from
# a reset to the next), so that DDIM, deterministic given the noise, maps similar observations to
# similar chunks and consecutive chunks keep to one of the demonstrations' modes
NOISES = ('fresh', 'fixed')
NOISE = 'fresh'


def draw_chunk(model: DiffusionPolicy, obs: torch.Tensor, generator: torch.Generator, scheduler,
               samples: int = 1, gripper_samples: int = GRIPPER_SAMPLES, noise: torch.Tensor | None = None) -> np.ndarray:
    """One chunk ``(C, 7)`` for one observation embedding ``(1, E)``: ``max(samples,
    gripper_samples)`` chunks drawn in one batch (from ``noise`` where given), the motion the mean
    of the first ``samples``, the gripper command the mean of the first ``gripper_samples``
    (:class:`PolicyRunner`)."""
    with torch.no_grad():
        chunks = model.act(obs.expand(max(samples, gripper_samples), -1), generator=generator, scheduler=scheduler,
                           noise=noise)
    out = chunks[:samples].mean(0)
    out[:, 6] = chunks[:gripper_samples, :, 6].mean(0)
    return out.numpy()


class PolicyRunner:
    """The model with its chunk executor: ``act(frame, goal_or_text)`` once per control step;
    ``execution`` and ``horizon`` as :class:`ChunkExecutor` takes them.

    Per prediction ``max(samples, gripper_samples)`` chunks are drawn in one batch: the motion is
    the mean of the first ``samples`` (one by default: a single sample keeps its speed), the gripper
    command the mean of the first ``gripper_samples``. The gripper label is binary and a diffusion
    sample of it scatters: on training windows whose labels are all "open", 6.7 % of single-sample
    chunks held a step below -0.5 (which closes the hand above the block, a failure the demos
    never recover from), 2.2 % with the mean of 8; for "closed" chunks (a dropped block) 4.0 % and
    0.8 %. With the mean the hysteresis of :class:`ChunkBuffer` changes the gripper only when most
    samples agree; in closed loop it completed no more tasks (47 against 54 of 135), so one sample
    stays the default."""

    def __init__(self, model: DiffusionPolicy, *, seed: int = 0, execution: str = EXECUTION,
                 horizon: int | None = None, samples: int = 1, gripper_samples: int = GRIPPER_SAMPLES,
                 noise: str = NOISE) -> None:
        if samples < 1:
            raise ValueError(f'samples: must be at least 1, got {samples}')
        if gripper_samples < 1:
            raise ValueError(f'gripper_samples: must be at least 1, got {gripper_samples}')
        if noise not in NOISES:
            raise ValueError(f'noise: {noise!r} is not one of {NOISES}')
        self.model = model.eval()
        self.scheduler = inference_scheduler(model.config)
        self.executor = ChunkExecutor(model.config.chunk, execution, horizon)
        self.samples = samples
        self.gripper_samples = gripper_samples
        self.noise = noise
        self.generator = torch.Generator().manual_seed(seed)
        self._noise = None  # noise 'fixed': the starting noise of every prediction until a reset

    @property
    def step(self) -> int:
        return self.executor.step

    @property
    def buffer(self) -> ChunkBuffer:
        return self.executor.buffer

    def reset(self, gripper: float | None = None) -> None:
        """Forget buffered predictions (a new goal, or after a hold); ``gripper`` (+1 open, -1
        closed) is the gripper's state now, where the next rollout starts from it. With noise
        'fixed' the next prediction draws a new starting noise."""
        self.executor.reset(gripper)
        self._noise = None

    def prepare(self, image: np.ndarray, size: int | None = None) -> torch.Tensor:
        return images_to_input(resize_frames(np.asarray(image)[None], size or self.model.config.image_size))

    def predict(self, frame: np.ndarray, goal: np.ndarray | None = None, text: np.ndarray | None = None,
                state: np.ndarray | None = None, wrist: np.ndarray | None = None) -> np.ndarray:
        """A chunk ``(C, 7)``: the motion the mean of ``samples`` sampled chunks, the gripper the
        mean of ``gripper_samples``."""
        c = self.model.config
        with torch.no_grad():
            obs = self.model.encode(self.prepare(frame), None if goal is None else self.prepare(goal),
                                    None if text is None else torch.as_tensor(text, dtype=torch.float32)[None],
                                    None if state is None else torch.as_tensor(state, dtype=torch.float32)[None],
                                    None if wrist is None else self.prepare(wrist, c.wrist_size))
        noise = None
        if self.noise == 'fixed':
            if self._noise is None:
                n = max(self.samples, self.gripper_samples)
                self._noise = torch.randn((n, c.chunk * 7), generator=self.generator)
            noise = self._noise
        return draw_chunk(self.model, obs, self.generator, self.scheduler, self.samples, self.gripper_samples, noise)

    def act(self, frame: np.ndarray, goal: np.ndarray | None = None, text: np.ndarray | None = None,
            state: np.ndarray | None = None, wrist: np.ndarray | None = None) -> np.ndarray:
        """The action ``(7,)`` for this step; advances the step counter. ``state`` is the robot
        state (:func:`taksie_policy.data.robot_state`) for models with a state input, ``wrist``
        the hand camera's frame for models with a wrist input."""
        return self.executor.next(lambda: self.predict(frame, goal, text, state, wrist))


def gripper_state(width: float) -> float:
    """+1 (open) or -1 (closed) from a measured gripper width (m)."""
    return 1.0 if width > OPEN_STATE_WIDTH else -1.0


@dataclass(frozen=True)
class Command:
    """One control step's output: the pose target, the gripper command, and whether the safety
    filter changed the action."""

    position: np.ndarray
    orientation: np.ndarray
    gripper: float
    clamped: bool


class PolicyStep:
    """The policy's control step, ROS-free, the same for the node and for `sim_check`.

    ``step(frame, pos, quat, ...)`` runs the model on the observation, averages the chunks and
    passes the action through the safety filter. With ``chain`` (pose targets) the target moves the
    previous one by the action, its lead over the measured pose capped, as Servo integrates
    twists; without (twists), it moves the measured pose. :meth:`hold` forgets the buffered chunks
    and the target chain, as after a hold or at the start of a rollout. Raises
    :class:`UnsafeAction`: the caller holds the arm. A model whose state holds the TCP's motion
    gets it from the measured pose of the previous step (none after a hold: the arm is at rest),
    scaled to one control step by the poses' ``stamp`` when given: a node wakes late or reads a pose
    older than its tick, and the motion over 0.04-0.1 s would otherwise read as the motion of one
    1/15 s step (it cost the graph lifts: docs/policy_rounds.md, eleventh round).
    """

    def __init__(self, runner: PolicyRunner, safety: SafetyConfig = SafetyConfig(), *, chain: bool = True) -> None:
        self.runner = runner
        self.safety = safety
        self.chain = chain
        self.reference = None
        self.previous = None  # the measured TCP pose of the last step and its stamp, for the motion state
        self.motion = np.zeros(6)  # the last motion state, kept while the pose has not been updated

    @property
    def uses_state(self) -> bool:
        return bool(self.runner.model.config.state_dim)

    @property
    def uses_wrist(self) -> bool:
        return bool(self.runner.model.config.wrist_size)

    def hold(self, width: float | None = None) -> None:
        """Start over: no buffered chunks, no previous target; ``width`` (m), the gripper's
        measured width, sets the gripper state the averaging starts from."""
        self.runner.reset(None if width is None else gripper_state(width))
        self.reference = None
        self.previous = None
        self.motion = np.zeros(6)

    def step(self, frame: np.ndarray, pos: np.ndarray, quat: np.ndarray, *, goal: np.ndarray | None = None,
             text: np.ndarray | None = None, arm_q: np.ndarray | None = None,
             width: float | None = None, wrist: np.ndarray | None = None, stamp: float | None = None) -> Command:
        """The command for this control step; ``stamp`` (s) is when ``pos, quat`` was measured."""
        state = None
        if self.uses_state:
            motion = None
            if self.runner.model.config.state_dim == MOTION_STATE_DIM:
                motion = self._motion(pos, quat, stamp)
            state = robot_state(arm_q, width, motion)
        self.previous = (np.asarray(pos, np.float64), np.asarray(quat, np.float64), stamp)
        action = self.runner.act(frame, goal, text, state, wrist if self.uses_wrist else None)
        target, tquat, grip, clamped = safe_target(action, pos, quat, self.safety, self.reference)
        if self.chain:
            self.reference = (target, tquat)
        return Command(target, tquat, grip, clamped)

    def _motion(self, pos: np.ndarray, quat: np.ndarray, stamp: float | None) -> np.ndarray:
        """The TCP's motion since the previous step, per control step of the model's rate."""
        if self.previous is None:
            motion = np.zeros(6)  # after a hold: the arm is at rest
        elif stamp is None or self.previous[2] is None:
            motion = tcp_motion(self.previous[:2], pos, quat)
        elif stamp - self.previous[2] <= 0.0:  # the same measurement again: nothing new to tell
            return self.motion
        else:
            period = 1.0 / self.runner.model.config.control_rate
            motion = tcp_motion(self.previous[:2], pos, quat) * (period / (stamp - self.previous[2]))
        self.motion = motion
        return motion
