"""PAD without its image half (n_future_frames=0): the comparison's ablation `pad_pose_only`."""

from __future__ import annotations

import pytest
import torch
from conftest import observation, randomize, tiny_config, tiny_stats, train_batch

from lerobot_pad.modeling_pad import PadPolicy


def test_a_pose_only_policy_learns_its_actions_and_predicts_no_frame():
    config = tiny_config(n_future_frames=0, action_horizon=8)
    policy = randomize(PadPolicy(config, dataset_stats=tiny_stats()))  # past DiT's zero-initialised gates
    loss, info = policy.forward(train_batch(config))
    assert info["image_loss"] == 0.0 and info["pose_loss"] > 0 and torch.isfinite(loss)
    loss.backward()
    # the current frame still conditions the poses: the image embedding gets a gradient
    assert policy.model.image_embed.proj.weight.grad.abs().sum() > 0
    policy.eval()
    policy.reset()
    action = policy.select_action(observation(config))
    assert action.shape == (2, config.action_dim) and torch.isfinite(action).all()
    assert policy.last_prediction.image_latents.shape[1] == 0  # nothing imagined


def test_the_current_frame_changes_a_pose_only_plan():
    config = tiny_config(n_future_frames=0, action_horizon=8)
    policy = randomize(PadPolicy(config, dataset_stats=tiny_stats())).eval()
    plans = []
    for seed in (1, 2):  # two observations, one noise draw
        torch.manual_seed(0)
        policy.reset()
        plans.append(policy.predict_action_chunk(observation(config, seed=seed)))
    assert not torch.allclose(plans[0], plans[1])


def test_zero_future_frames_needs_an_action_chunk_and_action_targets():
    with pytest.raises(ValueError, match="action_horizon"):
        tiny_config(n_future_frames=0, action_horizon=None)
    with pytest.raises(ValueError, match="pose_target=action"):
        tiny_config(n_future_frames=0, action_horizon=8, pose_target="state")
    with pytest.raises(ValueError, match="n_future_frames must be >= 0"):
        tiny_config(n_future_frames=-1)
