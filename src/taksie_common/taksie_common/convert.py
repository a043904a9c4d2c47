"""Message <-> numpy conversion, in one place for every node and for bag readers.

Readers are duck-typed on field names, so they take rclpy messages and rosbags' message classes
alike; writers build rclpy messages.
"""

import io

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped, TwistStamped
from sensor_msgs.msg import CameraInfo, Image, JointState

# encoding -> (channels, order of R, G, B in the pixel)
ENCODINGS = {'rgb8': (3, (0, 1, 2)), 'bgr8': (3, (2, 1, 0)), 'rgba8': (4, (0, 1, 2)),
             'bgra8': (4, (2, 1, 0)), 'mono8': (1, (0, 0, 0))}


class ImageError(ValueError):
    """An image message that cannot be read as an RGB frame."""


def to_time(seconds: float) -> Time:
    ns = int(round(seconds * 1e9))
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def from_time(stamp) -> float:
    return stamp.sec + stamp.nanosec * 1e-9


def image_to_rgb(msg) -> np.ndarray:
    """A sensor_msgs/Image (rgb8, bgr8, rgba8, bgra8 or mono8) as an (H, W, 3) uint8 RGB array."""
    enc = msg.encoding.lower()
    if enc not in ENCODINGS:
        raise ImageError(f'image encoding {msg.encoding!r} is not supported; use one of '
                         f'{sorted(ENCODINGS)}')
    channels, order = ENCODINGS[enc]
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    if h <= 0 or w <= 0:
        raise ImageError(f'image of {w}x{h} pixels is empty')
    if step < w * channels:
        raise ImageError(f'image step {step} is shorter than a row ({w} px x {channels} bytes)')
    data = np.frombuffer(bytes(msg.data), dtype=np.uint8)
    if data.size != step * h:
        raise ImageError(f'image data holds {data.size} bytes, but {h} rows of step {step} '
                         f'need {step * h}')
    pixels = data.reshape(h, step)[:, :w * channels].reshape(h, w, channels)
    if channels == 1:
        return np.repeat(pixels, 3, axis=2)
    return pixels[:, :, list(order)].copy() if order != (0, 1, 2) else pixels[:, :, :3].copy()


def compressed_to_rgb(msg) -> np.ndarray:
    """A sensor_msgs/CompressedImage (JPEG or PNG, whatever `format` says) as (H, W, 3) uint8 RGB."""
    from PIL import Image as PILImage, UnidentifiedImageError
    data = bytes(msg.data)
    try:
        with PILImage.open(io.BytesIO(data), formats=['JPEG', 'PNG']) as img:
            return np.asarray(img.convert('RGB')).copy()
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as err:
        raise ImageError(f'compressed image (format {msg.format!r}, {len(data)} bytes) is not a '
                         f'readable JPEG or PNG: {err}') from err


def rgb_to_image(rgb: np.ndarray, stamp: float, frame_id: str) -> Image:
    if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ImageError(f'expected an (H, W, 3) uint8 array, got {rgb.shape} {rgb.dtype}')
    msg = Image()
    msg.header.stamp = to_time(stamp)
    msg.header.frame_id = frame_id
    msg.height, msg.width = rgb.shape[:2]
    msg.encoding = 'rgb8'
    msg.is_bigendian = 0
    msg.step = rgb.shape[1] * 3
    msg.data = np.ascontiguousarray(rgb).tobytes()
    return msg


def camera_info(k: np.ndarray, width: int, height: int, stamp: float, frame_id: str) -> CameraInfo:
    msg = CameraInfo()
    msg.header.stamp = to_time(stamp)
    msg.header.frame_id = frame_id
    msg.width, msg.height = width, height
    msg.distortion_model = 'plumb_bob'
    msg.d = [0.0] * 5
    msg.k = [float(v) for v in k.reshape(-1)]
    msg.r = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    p = np.zeros((3, 4))
    p[:, :3] = k
    msg.p = [float(v) for v in p.reshape(-1)]
    return msg


def joint_state(names, position, velocity, effort, stamp: float) -> JointState:
    """Effort is always filled: rosbags' strict reader rejects Fast DDS bytes of an empty one."""
    msg = JointState()
    msg.header.stamp = to_time(stamp)
    msg.name = list(names)
    msg.position = [float(v) for v in position]
    msg.velocity = [float(v) for v in velocity]
    msg.effort = [float(v) for v in effort]
    return msg


def pose_stamped(pos, quat, stamp: float, frame_id: str) -> PoseStamped:
    msg = PoseStamped()
    msg.header.stamp = to_time(stamp)
    msg.header.frame_id = frame_id
    msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = (float(v) for v in pos)
    o = msg.pose.orientation
    o.x, o.y, o.z, o.w = (float(v) for v in quat)
    return msg


def pose_to_arrays(msg) -> tuple:
    """(position (3,), quaternion (4,) x, y, z, w) of a PoseStamped or Pose."""
    pose = getattr(msg, 'pose', msg)
    p, o = pose.position, pose.orientation
    return np.array([p.x, p.y, p.z]), np.array([o.x, o.y, o.z, o.w])


def twist_stamped(linear, angular, stamp: float, frame_id: str) -> TwistStamped:
    msg = TwistStamped()
    msg.header.stamp = to_time(stamp)
    msg.header.frame_id = frame_id
    t = msg.twist
    t.linear.x, t.linear.y, t.linear.z = (float(v) for v in linear)
    t.angular.x, t.angular.y, t.angular.z = (float(v) for v in angular)
    return msg


def twist_to_arrays(msg) -> tuple:
    t = getattr(msg, 'twist', msg)
    return (np.array([t.linear.x, t.linear.y, t.linear.z]),
            np.array([t.angular.x, t.angular.y, t.angular.z]))
