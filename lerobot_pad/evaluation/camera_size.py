"""lerobot-eval's camera frames at the size the demos were stored at.

LeRobot's Meta-World env renders 480x480, and lerobot-eval hands those frames to the policy as they are.
lerobot-pad-collect-metaworld stores the same renders resized (`resize_image`, antialiased bilinear), so
a policy trained on 96x96 demos is evaluated on frames five times larger unless it resizes them itself:
PAD and the diffusion policy do (`image_size`, `resize_shape`), ACT does not, and its convolutional
backbone then sees another picture than in training. `stored_camera_size(size)` resizes every camera
frame of the env's observations exactly as the collector did, before lerobot-eval turns them into the
policy's batch, so that every policy sees the frames of its demos.
"""

from __future__ import annotations

import contextlib
import functools
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np

from lerobot_pad.datasets.metaworld.recording import resize_image


def resized_frames(observations: Any, size: int) -> Any:
    """`observations` with every batch of camera frames (uint8, B x H x W x 3) resized to size x size as
    the collector stores them; everything else, nested dicts included, as it is."""
    if isinstance(observations, dict):
        return {key: resized_frames(value, size) for key, value in observations.items()}
    if isinstance(observations, np.ndarray) and observations.dtype == np.uint8 and observations.ndim == 4 \
            and observations.shape[-1] == 3 and observations.shape[1:3] != (size, size):
        return np.stack([resize_image(frame, size) for frame in observations])
    return observations


@contextlib.contextmanager
def stored_camera_size(size: int) -> Iterator[None]:
    """While open, lerobot-eval's rollouts give the policy camera frames of size x size (lerobot_eval's
    converters, compat.PATCH_POINTS["eval_camera_size"], resize the env's frames first)."""
    from lerobot_pad import compat

    if size < 1:
        raise ValueError(f"the camera size must be a positive number of pixels, got {size}")

    def resizing(convert: Callable[..., Any]) -> Callable[..., Any]:
        @functools.wraps(convert)
        def convert_resized(observations, *args, **kwargs):
            return convert(resized_frames(observations, size), *args, **kwargs)

        return convert_resized

    with compat.patched("eval_camera_size", resizing):  # the rollout looks them up when it runs
        yield
