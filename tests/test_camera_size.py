"""lerobot-pad-eval --image_size: the env's camera frames reach the policy resized exactly as the collector
stored its demos, through the converter lerobot-eval's rollout calls, and only while the flag is on."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from lerobot.scripts import lerobot_eval

from lerobot_pad import compat
from lerobot_pad.datasets.metaworld.recording import resize_image
from lerobot_pad.evaluation.camera_size import resized_frames, stored_camera_size


def _frames(batch: int = 2, side: int = 120) -> np.ndarray:
    return np.random.default_rng(0).integers(0, 256, (batch, side, side, 3), dtype=np.uint8)


def test_camera_frames_are_resized_as_the_collector_stores_them_and_nothing_else():
    frames, state = _frames(), np.ones((2, 4))
    out = resized_frames({"pixels": frames, "agent_pos": state, "nested": {"top": frames}}, 24)
    assert out["pixels"].shape == (2, 24, 24, 3) and out["pixels"].dtype == np.uint8
    for got, frame in zip(out["pixels"], frames, strict=True):
        np.testing.assert_array_equal(got, resize_image(frame, 24))
    np.testing.assert_array_equal(out["nested"]["top"], out["pixels"])
    assert out["agent_pos"] is state
    small = _frames(side=24)
    assert resized_frames({"pixels": small}, 24)["pixels"] is small  # already the size: untouched
    depth_like = np.zeros((2, 120, 120, 1), np.uint8)
    assert resized_frames(depth_like, 24) is depth_like


@pytest.mark.parametrize("name", [n for _, n in compat.patch_targets("eval_camera_size")])
def test_the_rollouts_converters_give_the_policy_the_stored_size_while_the_flag_is_on(name):
    """0.4.4's rollout converts with preprocess_observation; 0.5+ also with prepare_canonical_observation
    (Meta-World's frames already under LeRobot's keys)."""
    frames = _frames(batch=1)
    key = "pixels" if name == "preprocess_observation" else "observation.image"
    raw = {key: frames, "agent_pos": np.zeros((1, 4))}
    convert = getattr(lerobot_eval, name)
    with stored_camera_size(24):
        batch = getattr(lerobot_eval, name)(raw)
    assert getattr(lerobot_eval, name) is convert  # restored
    image = batch["observation.image"]
    assert tuple(image.shape) == (1, 3, 24, 24)
    expected = torch.from_numpy(resize_image(frames[0], 24).copy()).permute(2, 0, 1).float() / 255
    torch.testing.assert_close(image[0], expected)
    assert tuple(getattr(lerobot_eval, name)(raw)["observation.image"].shape) == (1, 3, 120, 120)
    with pytest.raises(ValueError, match="positive"), stored_camera_size(0):
        pass


def test_the_flag_is_checked():
    from lerobot_pad.cli.eval import main

    with pytest.raises(SystemExit, match="--image_size takes the side"):
        main(["--image_size=big", "--env.type=metaworld"])
