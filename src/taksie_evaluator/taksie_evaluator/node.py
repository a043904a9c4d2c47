"""`ros2 run taksie_evaluator node`: TaKSIE's progress evaluator on the graph.

Subscribes the camera (`image_topic`, sensor-data QoS) and the subgoal in force
(`/taksie/subgoal`, latched); publishes each frame's similarity to the subgoal on
`/taksie/progress` (std_msgs/Float32) and a request for the next subgoal on
`/taksie/subgoal_request` (std_msgs/String, JSON: reason "reached" or "timeout", similarity,
held_steps, stamp). The representation is a trained checkpoint (`encoder`) or `kind`
pixels / r3m / liv with `weights` (a published .pt file).
"""

import json

import torch
from rclpy.node import Node
from sensor_msgs.msg import Image
from std_msgs.msg import Float32, String

from taksie_common import contract as c
from taksie_common import messages
from taksie_learning import representation
from taksie_learning.representation import EncoderConfig
from taksie_ros.qos import profile
from taksie_ros.runtime import declare_parameters, float_param, int_param, spin, text_param

from .core import EvaluatorConfig, ProgressEvaluator

PARAMETERS = {
    'delta': (EvaluatorConfig.delta, float_param(-1.0, 1.0, 'similarity at which a subgoal counts as reached')),
    'lambda': (EvaluatorConfig.lam, int_param(1, 100000, 'control steps a subgoal may be held before a new one')),
    'control_rate': (EvaluatorConfig.control_rate, float_param(0.1, 1000.0, 'control steps per second (Hz)')),
    'encoder': ('checkpoints/representation', text_param(
        'trained encoder checkpoint directory; empty to use kind (and weights)')),
    'kind': ('pixels', text_param('without encoder: pixels, or r3m / liv with weights')),
    'weights': ('', text_param('published R3M or LIV .pt file (kind r3m / liv)')),
    'image_topic': (c.CAMERA_IMAGE.topic, text_param('camera image topic')),
    'threads': (1, int_param(0, 256, 'torch CPU threads for the embedding; 0 keeps torch\'s default (every core, '
                                    'whose idle threads spin beside the policy on a 2-core machine)')),
}


def _build_encoder(p: dict):
    if p['encoder']:
        return representation.load_encoder(p['encoder'])
    return representation.build_encoder(EncoderConfig(kind=p['kind'], weights=p['weights'] or None))


class EvaluatorNode(Node):
    def __init__(self, **kwargs):
        super().__init__('evaluator', **kwargs)
        p = declare_parameters(self, PARAMETERS)
        if p['threads']:
            torch.set_num_threads(p['threads'])
        self.core = ProgressEvaluator(_build_encoder(p), EvaluatorConfig(
            delta=p['delta'], lam=p['lambda'], control_rate=p['control_rate']))
        self.pub_progress = self.create_publisher(Float32, c.PROGRESS.topic, profile(c.PROGRESS))
        self.pub_request = self.create_publisher(String, c.SUBGOAL_REQUEST.topic,
                                                 profile(c.SUBGOAL_REQUEST))
        # Depth 1: when embedding falls behind, the newest frame is the one worth judging.
        self.create_subscription(Image, p['image_topic'], self._on_frame,
                                 profile(c.CAMERA_IMAGE, latest=True))
        self.create_subscription(Image, c.SUBGOAL.topic, self._on_subgoal, profile(c.SUBGOAL))
        enc = self.core.encoder.config
        self.get_logger().info(f'progress evaluator up: {enc.kind} encoder ({enc.dim}-d), '
                               f'delta {p["delta"]}, lambda {p["lambda"]} steps')

    def _on_subgoal(self, msg: Image) -> None:
        try:
            self.core.set_subgoal(messages.image_to_rgb(msg))
        except messages.ImageError as err:
            self.get_logger().error(f'subgoal image rejected, keeping the previous one: {err}')

    def _on_frame(self, msg: Image) -> None:
        try:
            frame = messages.image_to_rgb(msg)
        except messages.ImageError as err:
            self.get_logger().error(f'camera frame rejected: {err}', throttle_duration_sec=1.0)
            return
        stamp = messages.from_time(msg.header.stamp)
        verdict = self.core.observe(frame, stamp)
        if verdict is None:
            return
        self.pub_progress.publish(Float32(data=verdict.similarity))
        if verdict.request is not None:
            self.pub_request.publish(String(data=json.dumps({
                'reason': verdict.request, 'similarity': round(verdict.similarity, 4),
                'held_steps': round(verdict.held_steps, 2), 'stamp': stamp})))
            self.get_logger().info(f'next subgoal requested: {verdict.request} '
                                   f'(similarity {verdict.similarity:.3f}, {verdict.held_steps:.0f} steps)')


def main(args=None) -> None:
    spin(EvaluatorNode, args)
