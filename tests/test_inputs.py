"""lerobot_pad.inputs: a LeRobot batch at PAD's door, its bundles (current, presence, targets) and the
errors of a batch of the wrong shape, each naming the fix. A tiny PadPolicy (CPU, 24 px frames)."""

from __future__ import annotations

import pytest
import torch
from conftest import observation, train_batch

from lerobot_pad.features import POSE_IS_PAD, camera_is_pad
from lerobot_pad.model.dit import CAMERAS, IMAGE, POSE


@pytest.fixture
def policy(make_policy):
    return make_policy()


def test_a_training_batch_gives_the_current_values_presence_text_and_targets(policy):
    c = policy.config
    batch = train_batch(c, batch_size=3)
    current, present, text, clean = policy.inputs.training(batch, shift=False)
    latent = policy.spec.latent_size
    assert current[IMAGE].shape == (3, policy.spec.latent_channels, latent, latent)
    torch.testing.assert_close(current[POSE], batch["observation.state"][:, 0])  # the first delta row is "now"
    assert clean[IMAGE].shape == (3, c.n_future_frames * policy.spec.latent_channels, latent, latent)
    torch.testing.assert_close(clean[POSE], batch["action"].flatten(1))  # pose_target=action: the chunk
    assert present[IMAGE].tolist() == present[POSE].tolist() == [1.0, 1.0, 1.0] and CAMERAS not in present
    assert text.shape[0] == 3


def test_state_targets_are_the_k_future_states(make_policy):
    policy = make_policy(pose_target="state")
    batch = train_batch(policy.config, batch_size=2)
    clean = policy.inputs.targets(batch, policy.inputs.conditioning(batch)[1])
    torch.testing.assert_close(clean[POSE], batch["observation.state"][:, 1:].flatten(1))


def test_a_video_only_frame_has_no_pose_and_zeros_in_its_place(policy):
    batch = train_batch(policy.config, batch_size=2)
    batch[POSE_IS_PAD] = torch.tensor([[False], [True]])
    current, present, _, clean = policy.inputs.training(batch, shift=False)
    assert present[POSE].tolist() == [1.0, 0.0]
    assert (current[POSE][1] == 0).all() and (clean[POSE][1] == 0).all() and (clean[POSE][0] != 0).any()


def test_a_missing_camera_is_flagged_and_its_pixels_condition_nothing(policy):
    batch = observation(policy.config, batch_size=2)
    batch[camera_is_pad("observation.image")] = torch.tensor([[True], [False]])
    current, present, _ = policy.inputs.observation(batch)
    assert present[CAMERAS].tolist() == [[0.0], [1.0]]
    assert (current[IMAGE][0] == 0).all() and (current[IMAGE][1] != 0).any()


def test_an_observation_is_the_current_frame_only(policy):
    current, present, text = policy.inputs.observation(observation(policy.config, batch_size=2))
    assert current[IMAGE].shape[0] == current[POSE].shape[0] == text.shape[0] == 2
    assert present[POSE].tolist() == [1.0, 1.0]


# ---- batches of the wrong shape: each error names the fix ---------------------------------------------


def test_a_batch_without_the_state_or_a_camera_says_what_is_missing(policy):
    batch = observation(policy.config)
    with pytest.raises(KeyError, match="A robot or env must give every camera the policy saw"):
        policy.inputs.observation({k: v for k, v in batch.items() if k != "observation.image"})
    with pytest.raises(KeyError, match="PAD needs 'observation.state' in the batch"):
        policy.inputs.observation({k: v for k, v in batch.items() if k != "observation.state"})


def test_frames_and_states_of_different_rows_name_lerobots_delta_frames(policy):
    batch = train_batch(policy.config, batch_size=2)
    batch["observation.state"] = batch["observation.state"][:, 0]  # one row beside k+1 frames
    with pytest.raises(ValueError, match="the k\\+1 rows of every observation key .LeRobot's delta frames."):
        policy.inputs.training(batch, shift=False)
    batch["observation.image"] = batch["observation.image"][:, 0, 0]  # (B, H, W)
    with pytest.raises(ValueError, match="should each be \\(B, 3, H, W\\), or \\(B, k\\+1, 3, H, W\\)"):
        policy.inputs.training(batch, shift=False)


def test_a_wrong_number_of_frames_names_the_delta_timestamps(policy):
    batch = train_batch(policy.config, batch_size=2)
    batch["observation.image"] = batch["observation.image"][:, :2]  # k=2 needs 3
    batch["observation.state"] = batch["observation.state"][:, :2]
    with pytest.raises(ValueError, match="k\\+1=3 frames per sample .*load the dataset with the policy's delta "
                                         "timestamps"):
        policy.inputs.training(batch, shift=False)


def test_a_current_frame_only_without_the_latent_cache_names_latent_cache_off(policy):
    batch = observation(policy.config, batch_size=2)
    batch["action"] = torch.zeros(2, policy.config.action_horizon, policy.config.action_dim)
    with pytest.raises(ValueError, match="--policy.latent_cache=off"):
        policy.inputs.training(batch, shift=False)


def test_a_state_of_another_robot_names_fine_tuning(policy):
    batch = observation(policy.config)
    batch["observation.state"] = torch.zeros(2, policy.config.state_dim + 1)
    with pytest.raises(ValueError, match="fine-tune this one on that robot's data"):
        policy.inputs.observation(batch)


def test_a_grey_camera_is_refused_as_not_rgb(policy):
    batch = observation(policy.config)
    batch["observation.image"] = batch["observation.image"][:, :1]
    with pytest.raises(ValueError, match="PAD expects RGB"):
        policy.inputs.observation(batch)


def test_pose_targets_missing_from_the_batch_name_the_key(policy):
    batch = train_batch(policy.config, batch_size=2)
    del batch["action"]
    with pytest.raises(KeyError, match="PAD needs 'action' in the batch for its pose targets"):
        policy.inputs.training(batch, shift=False)
