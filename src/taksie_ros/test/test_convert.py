"""Message <-> numpy conversion: every encoding the readers accept, and the errors they raise."""

import numpy as np
import pytest
from sensor_msgs.msg import Image

from taksie_common import messages
from taksie_ros import convert


def frame(h=4, w=5) -> np.ndarray:
    return np.random.default_rng(0).integers(0, 256, (h, w, 3), dtype=np.uint8)


def image(data: bytes, h: int, w: int, encoding: str, step: int) -> Image:
    return Image(height=h, width=w, encoding=encoding, step=step, data=data)


def test_rgb8_round_trip_keeps_pixels_and_stamp():
    rgb = frame()
    msg = convert.rgb_to_image(rgb, 12.345678901, 'cam')
    assert (msg.height, msg.width, msg.step, msg.encoding) == (4, 5, 15, 'rgb8')
    assert messages.from_time(msg.header.stamp) == pytest.approx(12.345678901, abs=1e-9)
    assert np.array_equal(messages.image_to_rgb(msg), rgb)


@pytest.mark.parametrize('encoding, pixels', [
    ('bgr8', lambda f: f[:, :, ::-1]),
    ('rgba8', lambda f: np.concatenate([f, np.full(f.shape[:2] + (1,), 255, np.uint8)], 2)),
    ('bgra8', lambda f: np.concatenate([f[:, :, ::-1], np.zeros(f.shape[:2] + (1,), np.uint8)], 2)),
])
def test_other_colour_encodings_read_as_rgb(encoding, pixels):
    rgb = frame()
    raw = np.ascontiguousarray(pixels(rgb))
    msg = image(raw.tobytes(), 4, 5, encoding, raw.shape[1] * raw.shape[2])
    assert np.array_equal(messages.image_to_rgb(msg), rgb)


def test_mono8_and_padded_rows():
    gray = np.arange(12, dtype=np.uint8).reshape(3, 4)
    padded = np.concatenate([gray, np.zeros((3, 4), np.uint8)], axis=1)  # step 8 for 4 pixels
    out = messages.image_to_rgb(image(padded.tobytes(), 3, 4, 'mono8', 8))
    assert out.shape == (3, 4, 3) and np.array_equal(out[:, :, 1], gray)


@pytest.mark.parametrize('msg, match', [
    (image(b'\0' * 60, 4, 5, 'yuv422', 15), 'encoding'),
    (image(b'\0' * 59, 4, 5, 'rgb8', 15), '59 bytes'),
    (image(b'\0' * 60, 4, 5, 'rgb8', 12), 'step 12'),
    (image(b'', 0, 5, 'rgb8', 15), 'empty'),
])
def test_malformed_images_raise_an_error_naming_the_problem(msg, match):
    with pytest.raises(messages.ImageError, match=match):
        messages.image_to_rgb(msg)


def test_pose_and_twist_round_trip():
    msg = convert.pose_stamped([0.1, 0.2, 0.3], [0.0, 0.0, 0.6, 0.8], 1.5, 'base')
    pos, quat = messages.pose_to_arrays(msg)
    assert np.allclose(pos, [0.1, 0.2, 0.3]) and np.allclose(quat, [0, 0, 0.6, 0.8])
    lin, ang = messages.twist_to_arrays(convert.twist_stamped([1, 2, 3], [4, 5, 6], 0.0, 'base'))
    assert np.allclose(lin, [1, 2, 3]) and np.allclose(ang, [4, 5, 6])


def test_joint_state_always_carries_effort():
    msg = convert.joint_state(['a', 'b'], [1.0, 2.0], [0.0, 0.0], [0.0, 0.0], 0.0)
    assert list(msg.effort) == [0.0, 0.0]
