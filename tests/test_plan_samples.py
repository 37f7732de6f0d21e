"""Acting with the mean of several plans (config.plan_samples): the poses are the mean of the draws that
one-draw sampling gives for the observation repeated, the frames are the first draw's."""

from __future__ import annotations

import pytest
import torch
from conftest import observation, randomize

from lerobot_pad import PadConfig


def _repeated(obs: dict, n: int) -> dict:
    return {k: v.repeat_interleave(n, 0) if torch.is_tensor(v) else [t for t in v for _ in range(n)] for k, v in obs.items()}


def test_the_plan_is_the_mean_of_the_draws(make_policy):
    one = randomize(make_policy()).eval()
    many = randomize(make_policy(plan_samples=4)).eval()
    obs = observation(one.config, batch_size=2)
    torch.manual_seed(5)
    draws = one.predict(_repeated(obs, 4))  # the same noise, drawn as a batch of 2 x 4
    torch.manual_seed(5)
    plan = many.predict(obs)
    assert plan.poses.shape == (2, *one.pose_shape)
    torch.testing.assert_close(plan.poses, draws.poses.view(2, 4, *one.pose_shape).mean(1))
    torch.testing.assert_close(plan.image_latents, draws.image_latents.view(2, 4, *draws.image_latents.shape[1:])[:, 0])
    spread = draws.poses.view(2, 4, -1).std(1).mean()
    assert spread > 1e-3  # the draws differ: the mean is not one of them
    # select_action follows the averaged plan
    many.reset()
    torch.manual_seed(5)
    action = many.select_action(obs)
    torch.testing.assert_close(action, plan.poses[:, 0])


def test_plan_samples_below_one_is_refused():
    with pytest.raises(ValueError, match="plan_samples must be >= 1"):
        PadConfig(plan_samples=0)
