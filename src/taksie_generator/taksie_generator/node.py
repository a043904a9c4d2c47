"""`ros2 run taksie_generator node`: TaKSIE's subgoal generator on the graph.

Subscribes the language command (`/taksie/command`, latched String), the camera (`image_topic`,
sensor-data QoS, newest frame kept) and the evaluator's requests (`/taksie/subgoal_request`).
A new command starts an episode and generates its first subgoal from the latest frame; each request
appends the then-latest frame to the progress history and generates the next. Every subgoal is
published on `/taksie/subgoal` (latched Image, at the generator's resolution, stamped with the frame
it was made from) with `/taksie/subgoal_info` beside it (latched String, JSON: episode, index,
instruction, negative_prompt, reason, stamp, seconds).

Sampling runs on a worker thread, so callbacks never wait on it, at a low CPU priority
(`sampler_nice`), so that on shared cores the control loop (driver or sim, policy, evaluator) runs
first. A new command interrupts the subgoal being sampled (between denoising steps) and starts
over; requests that arrive while a subgoal is being made are answered by that subgoal.
"""
from __future__ import annotations

import json
import os
import threading
from dataclasses import dataclass

import torch
from rclpy.node import Node
from sensor_msgs.msg import Image
from std_msgs.msg import String

from taksie_common import contract as c
from taksie_common import messages
from taksie_learning import representation
from taksie_ros import convert
from taksie_ros.qos import profile
from taksie_ros.runtime import declare_parameters, float_param, int_param, spin, text_param

from .core import SamplingConfig, SubgoalPlanner, text_encoder_for
from .model import load_generator
from .sampling import Interrupted

_SAMPLING = SamplingConfig()  # the one source of the sampling defaults
# Sampling at the control loop's priority cost TaKSIE its rotations through the graph on two
# cores (2 of 24 red-block rotation rollouts against 4 of 8 at nice 19; README, the generator)
SAMPLER_NICE = 19
PARAMETERS = {
    'checkpoint': ('checkpoints/generator', text_param('generator checkpoint directory')),
    'encoder': ('checkpoints/representation', text_param(
        'representation M the generator was trained with (feeds the progress GRU)')),
    'text_encoder': ('', text_param('CLIP text encoder directory; empty: the pretrained model\'s CLIP, '
                                    'or the packaged MiniLM')),
    'steps': (_SAMPLING.steps, int_param(1, 1000, 'DDIM steps per subgoal (paper: 50)')),
    'text_scale': (_SAMPLING.text_scale, float_param(0.0, 20.0, 'text guidance scale s_txt')),
    'image_scale': (_SAMPLING.image_scale, float_param(0.0, 20.0, 'image guidance scale s_img')),
    'seed': (_SAMPLING.seed, int_param(0, 2 ** 31 - 1, 'with the episode\'s first frame and i, the seed of subgoal i')),
    'candidates': (_SAMPLING.candidates, int_param(1, 64, 'samples per subgoal; above 1 the medoid in M is '
                                                         'published (costs about K times the sampling)')),
    'history_merge': (0.0, float_param(0.0, 1.0, 'similarity in M at which a request\'s frame replaces the '
                                                 'history\'s last point instead of extending it (0: never, '
                                                 'the paper\'s history)')),
    'eta': (_SAMPLING.eta, float_param(0.0, 1.0, 'noise of each DDIM step (0: deterministic DDIM, 1: '
                                               'ancestral, as DDPM; drawn from the seed)')),
    'negative_prompts': (_SAMPLING.negative_prompts, text_param('antonym negative prompts from the task table')),
    'progress': (_SAMPLING.progress, text_param('feed the progress history to the GRU (false: the ablation)')),
    'image_topic': (c.CAMERA_IMAGE.topic, text_param('camera image topic')),
    'threads': (1, int_param(0, 256, 'torch CPU threads for sampling; 0 keeps torch\'s default. One '
                                     'leaves the other core of a 2-core machine to the policy')),
    'sampler_nice': (SAMPLER_NICE, int_param(0, 19, 'nice value of the sampling thread (0-19; higher: '
                                                    'yields the cores to the control loop; 0: as started)')),
}


@dataclass
class _Job:
    episode: int
    reason: str  # 'instruction' or the evaluator's request reason


class GeneratorNode(Node):
    def __init__(self, **kwargs):
        super().__init__('generator', **kwargs)
        p = declare_parameters(self, PARAMETERS)
        if p['threads']:
            torch.set_num_threads(p['threads'])
        model = load_generator(p['checkpoint'])
        self.planner = SubgoalPlanner(
            model, representation.load_encoder(p['encoder']), text_encoder_for(model.config, p['text_encoder']),
            SamplingConfig(steps=p['steps'], text_scale=p['text_scale'], image_scale=p['image_scale'],
                           seed=p['seed'], candidates=p['candidates'], history_merge=p['history_merge'] or None,
                           eta=p['eta'], negative_prompts=bool(p['negative_prompts']), progress=bool(p['progress'])))
        self.pub_subgoal = self.create_publisher(Image, c.SUBGOAL.topic, profile(c.SUBGOAL))
        self.pub_info = self.create_publisher(String, c.SUBGOAL_INFO.topic, profile(c.SUBGOAL_INFO))
        self.create_subscription(String, c.COMMAND.topic, self._on_command, profile(c.COMMAND))
        self.create_subscription(String, c.SUBGOAL_REQUEST.topic, self._on_request, profile(c.SUBGOAL_REQUEST))
        self.create_subscription(Image, p['image_topic'], self._on_frame,
                                 profile(c.CAMERA_IMAGE, latest=True))
        self._cv = threading.Condition()
        self._frame = None  # (rgb, stamp, frame_id) of the newest good camera frame
        self._episode = 0  # bumped by every accepted command
        self._instruction: str | None = None
        self._job: _Job | None = None  # waiting for the worker
        self._busy = False
        self._closing = False
        self._planned = 0  # the episode the planner holds (worker thread only)
        self._worker = threading.Thread(target=self._work, args=(p['sampler_nice'],), name='subgoal-sampler',
                                        daemon=True)
        self._worker.start()
        m = self.planner.model.config
        self.get_logger().info(f'subgoal generator up: {m.image_size} px, {p["steps"]} DDIM steps, '
                               f'guidance text {p["text_scale"]} image {p["image_scale"]}')

    # --- callbacks (executor thread): only bookkeeping ---

    def _on_frame(self, msg: Image) -> None:
        try:
            rgb = messages.image_to_rgb(msg)
        except messages.ImageError as err:
            self.get_logger().error(f'camera frame rejected: {err}', throttle_duration_sec=1.0)
            return
        with self._cv:
            self._frame = (rgb, messages.from_time(msg.header.stamp), msg.header.frame_id)
            self._cv.notify_all()

    def _on_command(self, msg: String) -> None:
        instruction = msg.data.strip()
        if not instruction:
            self.get_logger().error('empty command rejected; the current episode goes on')
            return
        with self._cv:
            self._episode += 1
            self._instruction = instruction
            self._job = _Job(self._episode, 'instruction')
            self._cv.notify_all()
        self.get_logger().info(f'episode {self._episode}: "{instruction}"')

    def _on_request(self, msg: String) -> None:
        try:
            reason = str(json.loads(msg.data).get('reason', 'request'))
        except (ValueError, AttributeError):
            reason = 'request'
        with self._cv:
            if self._instruction is None:
                self.get_logger().warning('subgoal requested before any command; ignored',
                                          throttle_duration_sec=5.0)
            elif self._busy or self._job is not None:
                self.get_logger().debug('subgoal requested while one is being made; that one answers it')
            else:
                self._job = _Job(self._episode, reason)
                self._cv.notify_all()

    # --- the worker thread ---

    def _work(self, nice: int) -> None:
        # Linux: PRIO_PROCESS 0 is this thread only; a thread may raise its own nice value, never lower it
        os.setpriority(os.PRIO_PROCESS, 0, max(nice, os.getpriority(os.PRIO_PROCESS, 0)))
        while True:
            with self._cv:
                self._cv.wait_for(lambda: self._closing or (self._job is not None and self._frame is not None))
                if self._closing:
                    return
                job, (frame, stamp, frame_id) = self._job, self._frame
                instruction = self._instruction
                self._job, self._busy = None, True
            try:
                self._make(job, instruction, frame, stamp, frame_id)
            except Exception as err:  # a failed subgoal must not kill the worker  # noqa: BLE001
                self.get_logger().error(f'episode {job.episode}: subgoal generation failed: {err}')
            finally:
                with self._cv:
                    self._busy = False

    def _stale(self, episode: int) -> bool:
        return self._closing or self._episode != episode

    def _make(self, job: _Job, instruction: str, frame, stamp: float, frame_id: str) -> None:
        if job.reason == 'instruction' or self._planned != job.episode:
            self.planner.begin(instruction)
            self._planned = job.episode
        try:
            goal = self.planner.next(frame, interrupt=lambda: self._stale(job.episode))
        except Interrupted:
            self.get_logger().info(f'episode {job.episode}: subgoal abandoned for a new command')
            return
        with self._cv:
            if self._stale(job.episode):
                return
            self._busy = False  # a request that answers this subgoal must find the worker free
            self.pub_subgoal.publish(convert.rgb_to_image(goal.image, stamp, frame_id))
            self.pub_info.publish(String(data=json.dumps({
                'episode': job.episode, 'index': goal.index, 'instruction': goal.instruction,
                'negative_prompt': goal.negative_prompt, 'reason': job.reason, 'stamp': stamp,
                'history_len': goal.history_len, 'seconds': round(goal.seconds, 3)})))
        self.get_logger().info(f'episode {job.episode}: subgoal {goal.index} ({job.reason}) '
                               f'in {goal.seconds:.2f} s')

    def destroy_node(self) -> None:
        with self._cv:
            self._closing = True
            self._cv.notify_all()
        self._worker.join(timeout=30.0)
        super().destroy_node()


def main(args=None) -> None:
    spin(GeneratorNode, args)
