"""Message -> numpy readers, ROS-free: for nodes and for bag readers alike.

Duck-typed on field names, so they read rclpy messages and rosbags' message classes alike
(their writers, which build rclpy messages, are `taksie_ros.convert`).
"""

import io

import numpy as np


# encoding -> (channels, order of R, G, B in the pixel)
ENCODINGS = {'rgb8': (3, (0, 1, 2)), 'bgr8': (3, (2, 1, 0)), 'rgba8': (4, (0, 1, 2)),
             'bgra8': (4, (2, 1, 0)), 'mono8': (1, (0, 0, 0))}


class ImageError(ValueError):
    """An image message that cannot be read as an RGB frame."""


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


def pose_to_arrays(msg) -> tuple:
    """(position (3,), quaternion (4,) x, y, z, w) of a PoseStamped or Pose."""
    pose = getattr(msg, 'pose', msg)
    p, o = pose.position, pose.orientation
    return np.array([p.x, p.y, p.z]), np.array([o.x, o.y, o.z, o.w])


def twist_to_arrays(msg) -> tuple:
    t = getattr(msg, 'twist', msg)
    return (np.array([t.linear.x, t.linear.y, t.linear.z]),
            np.array([t.angular.x, t.angular.y, t.angular.z]))
