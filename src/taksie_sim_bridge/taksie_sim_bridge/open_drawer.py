"""The main job for now: bring up the sim bridge, open the drawer by a scripted motion over ROS,
and write PNGs of the camera view before and after.

    ros2 run taksie_sim_bridge open_drawer --out out/main [--seed 3] [--real-time-factor 0]
"""

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import rclpy
from geometry_msgs.msg import PoseStamped
from PIL import Image as PILImage
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import Image
from std_msgs.msg import Float64, String

from taksie_common import contract as c
from taksie_common import messages
from taksie_common.contract import CONTROL_RATE
from taksie_common.scene_state import SceneState
from taksie_ros import convert, launch
from taksie_ros.qos import profile

from . import scripted



class DrawerClient(Node):
    def __init__(self):
        super().__init__('open_drawer', parameter_overrides=[
            Parameter('use_sim_time', Parameter.Type.BOOL, True)])
        self.frame = None
        self.scene = None
        self.success = None
        self.tcp = None
        self.create_subscription(Image, c.CAMERA_IMAGE.topic, self._on_image, profile(c.CAMERA_IMAGE))
        self.create_subscription(String, c.SIM_SCENE_STATE.topic, self._on_scene, profile(c.SIM_SCENE_STATE))
        self.create_subscription(String, c.SIM_TASK_SUCCESS.topic, self._on_success,
                                 profile(c.SIM_TASK_SUCCESS))
        self.create_subscription(PoseStamped, c.CURRENT_POSE.topic, self._on_pose, profile(c.CURRENT_POSE))
        self.pub_target = self.create_publisher(PoseStamped, c.TARGET_POSE.topic, profile(c.TARGET_POSE))
        self.pub_gripper = self.create_publisher(Float64, c.GRIPPER_WIDTH.topic, profile(c.GRIPPER_WIDTH))
        self.pub_reset = self.create_publisher(String, c.SIM_RESET.topic, profile(c.SIM_RESET))
        self.pub_task = self.create_publisher(String, c.SIM_TASK.topic, profile(c.SIM_TASK))

    def _on_image(self, msg):
        self.frame = (messages.from_time(msg.header.stamp), messages.image_to_rgb(msg))

    def _on_scene(self, msg):
        self.scene = json.loads(msg.data)

    def _on_success(self, msg):
        self.success = json.loads(msg.data)

    def _on_pose(self, msg):
        self.tcp = messages.pose_to_arrays(msg)[0]

    def now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def spin_until(self, condition, timeout: float, what: str) -> None:
        end = time.monotonic() + timeout
        while not condition():
            if time.monotonic() > end:
                raise TimeoutError(f'timed out after {timeout} s waiting for {what}')
            rclpy.spin_once(self, timeout_sec=0.02)

    def frame_after(self, stamp: float, timeout: float = 30.0) -> np.ndarray:
        self.spin_until(lambda: self.frame is not None and self.frame[0] > stamp, timeout,
                        f'a camera frame after t = {stamp:.2f} s')
        return self.frame[1]


def run(out: Path, seed: int, real_time_factor: float, width: int) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    log = open(out / 'sim_bridge.log', 'w')
    bridge = launch.start('taksie_sim_bridge', 'node', {
        'seed': seed, 'real_time_factor': real_time_factor,
        'camera_width': width, 'camera_height': width}, log=log)
    rclpy.init()
    client = DrawerClient()
    wall_start = time.monotonic()
    try:
        client.spin_until(lambda: client.scene is not None and client.tcp is not None
                          and client.frame is not None, 60.0, 'the sim bridge to come up')
        state = SceneState.from_dict(client.scene)
        if state.drawer > 0.05:  # start from a closed drawer, keeping the rest of the scene
            state.drawer = 0.0
            episode = client.scene['episode']
            client.pub_reset.publish(String(data=json.dumps({'state': state.to_dict(), 'id': 'closed'})))
            client.spin_until(lambda: client.scene['episode'] > episode, 10.0, 'the reset')
        client.pub_task.publish(String(data='open_drawer'))
        client.spin_until(lambda: client.success is not None, 10.0, 'the task to start')
        before = client.frame_after(client.now())
        follower = scripted.Follower(scripted.open_drawer(state))
        next_step = client.now()
        while not follower.done:
            rclpy.spin_once(client, timeout_sec=0.005)
            now = client.now()
            if now < next_step:
                continue
            next_step = now + 1.0 / CONTROL_RATE
            pos, quat, width_cmd = follower.update(client.tcp, now)
            client.pub_target.publish(convert.pose_stamped(pos, quat, now, 'base'))
            client.pub_gripper.publish(Float64(data=float(width_cmd)))
        after = client.frame_after(client.now())
        client.spin_until(lambda: client.success['stamp'] >= client.now() - 0.2, 10.0, 'the success report')
        result = {'task': 'open_drawer', 'success': client.success['success'],
                  'drawer_start': state.drawer, 'drawer_end': client.scene['drawer'],
                  'sim_seconds': round(client.now(), 3),
                  'wall_seconds': round(time.monotonic() - wall_start, 3),
                  'seed': seed, 'real_time_factor': real_time_factor}
    finally:
        client.destroy_node()
        rclpy.try_shutdown()
        launch.stop(bridge)
        log.close()
    PILImage.fromarray(before).save(out / 'before.png')
    PILImage.fromarray(after).save(out / 'after.png')
    PILImage.fromarray(np.concatenate([before, after], axis=1)).save(out / 'before_after.png')
    (out / 'result.json').write_text(json.dumps(result, indent=2) + '\n')
    return result


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--out', type=Path, default=Path('out/main'))
    parser.add_argument('--seed', type=int, default=3)
    parser.add_argument('--real-time-factor', type=float, default=0.0,
                        help='sim seconds per wall second; 0 = as fast as possible (default)')
    parser.add_argument('--size', type=int, default=200, help='camera width and height (px)')
    args = parser.parse_args(rclpy.utilities.remove_ros_args(argv or sys.argv)[1:])
    result = run(args.out, args.seed, args.real_time_factor, args.size)
    print(json.dumps(result))
    print(f'wrote {args.out}/before.png, after.png, before_after.png, result.json')
    sys.exit(0 if result['success'] else 1)
