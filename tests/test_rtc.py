"""Real-Time Chunking: PAD's plan continues the actions already committed to the robot.

`predict_action_chunk(batch, inference_delay=d, prev_chunk_left_over=left_over)` inpaints the left-over
into the pose token at every denoising step (LeRobot's RTC prefix weights: 1 for the first d actions,
then falling to 0 at execution_horizon). Checked offline on a tiny PAD trained for a few hundred steps on
a task whose action chunk the state decides (so that "the policy's distribution" is something it
learned): the first d actions come back as committed (to 1e-6), the rest stays within 0.05 of the
unconstrained plans of the same observation (a normalised action spans [-1, 1]), and a committed prefix
the policy would never plan is left smoothly. LeRobot 0.7's rollout with --inference.type=rtc is
tests/test_rollout.py's.
"""

from __future__ import annotations

import pytest
import torch
from conftest import TASKS, tiny_config, tiny_stats

from lerobot_pad import PadPolicy
from lerobot_pad.compat import _module_exists

PREFIX_TOLERANCE = 1e-6  # the committed actions come back exactly (the inpainting's last blend has weight 1)
TAIL_TOLERANCE = 0.05  # mean |RTC - unconstrained| beyond execution_horizon, normalised actions in [-1, 1]


def _chunk(state: torch.Tensor, horizon: int) -> torch.Tensor:
    """The task's action chunk: from the state's first three values linearly to 0, (B, horizon, 3) (the
    images, faint noise, say nothing)."""
    return state[:, None, :3] * torch.linspace(1, 0, horizon)[None, :, None]


def _observation(state: torch.Tensor) -> dict:
    return {"observation.image": torch.rand(len(state), 3, 24, 24) * 0.1 + 0.45, "observation.state": state,
            "task": [TASKS[0]] * len(state)}


@pytest.fixture(scope="module")
def trained() -> PadPolicy:
    """A tiny PAD (8 actions per plan) trained for 250 steps (about 10 s on one CPU thread)."""
    torch.manual_seed(0)
    config = tiny_config(n_future_frames=2, frame_interval=4, num_inference_steps=10, solver="dpmsolver++",
                         prediction_type="sample", latent_cache="off")
    policy = PadPolicy(config, dataset_stats=tiny_stats())
    horizon = policy.pose_shape[0]
    optimizer = torch.optim.AdamW(policy.get_optim_params(), lr=1e-3)
    policy.train()
    for _ in range(250):
        state = torch.rand(32, config.n_future_frames + 1, 4) * 2 - 1
        batch = {"observation.image": torch.rand(32, config.n_future_frames + 1, 3, 24, 24) * 0.1 + 0.45,
                 "observation.state": state, "action": _chunk(state[:, 0], horizon), "task": [TASKS[0]] * 32}
        loss, _ = policy.forward(batch)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    return policy.eval()


def _plans(policy: PadPolicy, observation: dict, n: int, **rtc) -> torch.Tensor:
    return torch.stack([policy.predict_action_chunk(observation, **rtc)[0] for _ in range(n)])


def test_the_chunk_size_is_the_action_horizon_and_pad_declares_rtc(make_policy):
    policy = make_policy(n_future_frames=2, frame_interval=4, n_action_steps=3)
    assert policy.config.chunk_size == policy.config.action_horizon == 8
    assert policy.supports_rtc()
    poses = make_policy(pose_target="state", executor="pose_controller")
    assert poses.config.chunk_size is None and not poses.supports_rtc()


@pytest.mark.skipif(not _module_exists("lerobot.policies.chunk"), reason="LeRobot 0.7's chunk runners")
def test_lerobots_chunk_runners_accept_pad(make_policy):
    from lerobot.inference import supports_rtc_inference, validate_local_chunk_policy
    from lerobot.policies.chunk import ExecutionMode

    # latent_cache="off" makes observation_delta_indices training's k+1 frames: acting still reads one
    spec = validate_local_chunk_policy(make_policy(n_future_frames=2, frame_interval=4, n_action_steps=3,
                                                   latent_cache="off"))
    assert (spec.prediction_steps, spec.execution_steps) == (8, 3)
    assert ExecutionMode.RTC_GUIDED in spec.modes and spec.current_observation_only
    assert supports_rtc_inference(make_policy())
    with pytest.raises(ValueError, match="pose_target='state'.*no action chunk"):
        validate_local_chunk_policy(make_policy(pose_target="state", executor="pose_controller"))


def test_the_plan_holds_the_committed_actions_and_stays_on_the_policys_plan(trained):
    torch.manual_seed(1)
    observation = _observation(torch.tensor([[-0.8, 0.5, 0.3, 0.0]]))
    free = _plans(trained, observation, 6)
    truth = _chunk(observation["observation.state"], trained.pose_shape[0])[0]
    assert (free - truth).abs().mean() < 0.1  # it learned the task: the comparison below means something
    horizon = 6  # the left-over: 6 actions of an earlier plan (LeRobot pads it to execution_horizon)
    for delay in (0, 2, 4):
        rtc = torch.stack([trained.predict_action_chunk(observation, inference_delay=delay,
                                                        prev_chunk_left_over=free[i, :horizon])[0] for i in range(6)])
        assert rtc.shape == free.shape
        torch.testing.assert_close(rtc[:, :delay], free[:, :delay], atol=PREFIX_TOLERANCE, rtol=0)
        beyond = slice(horizon, None)  # weight 0: the policy's own plan, conditioned on what was committed
        assert (rtc[:, beyond] - free[:, beyond]).abs().mean() < TAIL_TOLERANCE, delay


def test_a_prefix_it_would_never_plan_is_left_smoothly(trained):
    torch.manual_seed(2)
    observation = _observation(torch.tensor([[-0.8, 0.5, 0.3, 0.0]]))
    free = _plans(trained, observation, 4).mean(0)
    committed = torch.full((6, 3), 0.9)  # far from the plan (-0.8 falling to 0 on the first dimension)
    rtc = trained.predict_action_chunk(observation, inference_delay=3, prev_chunk_left_over=committed)[0]
    torch.testing.assert_close(rtc[:3], committed[:3], atol=PREFIX_TOLERANCE, rtol=0)
    gap = (rtc[:, 0] - free[:, 0]).abs()  # from the committed 0.9 to the plan, step by step ...
    assert rtc[3, 0] < 0.9 and torch.all(gap[3:].diff() < 0) and gap[3] < gap[2]
    assert (rtc[-2:] - free[-2:]).abs().mean() < 0.1  # ... back on the policy's own plan by the chunk's end


def test_rtc_with_several_plan_samples_and_the_prefix_weights_of_the_rollouts_rtc_config(make_policy):
    from conftest import observation, randomize
    from lerobot.configs.types import RTCAttentionSchedule
    from lerobot.policies.rtc.configuration_rtc import RTCConfig

    policy = randomize(make_policy(n_future_frames=2, frame_interval=4, plan_samples=3)).eval()
    left_over = torch.rand(5, 3) * 2 - 1
    chunk = policy.predict_action_chunk(observation(policy.config, batch_size=1), inference_delay=2,
                                        prev_chunk_left_over=left_over)
    torch.testing.assert_close(chunk[0, :2], left_over[:2], atol=PREFIX_TOLERANCE, rtol=0)
    # lerobot-rollout sets config.rtc_config and calls init_rtc_processor: its schedule and horizon weigh the prefix
    policy.config.rtc_config = RTCConfig(prefix_attention_schedule=RTCAttentionSchedule.ZEROS, execution_horizon=4)
    policy.init_rtc_processor()
    weight = policy.committed_actions(left_over, 2, 1).weight.view(8, 3)[:, 0]
    assert weight.tolist() == [1, 1, 0, 0, 0, 0, 0, 0]
    policy.config.rtc_config = RTCConfig(execution_horizon=4)  # LINEAR, LeRobot's default
    policy.init_rtc_processor()
    weight = policy.committed_actions(left_over, 1, 1).weight.view(8, 3)[:, 0]
    assert weight[0] == 1 and 0 < weight[2] < weight[1] < 1 and weight[4:].eq(0).all()


def test_a_left_over_of_another_action_size_is_refused(make_policy):
    from conftest import observation

    policy = make_policy()
    with pytest.raises(ValueError, match=r"prev_chunk_left_over \(4, 5\) must be \(T, 3\)"):
        policy.predict_action_chunk(observation(policy.config, batch_size=1), inference_delay=1,
                                    prev_chunk_left_over=torch.zeros(4, 5))
