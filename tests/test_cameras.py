"""Several cameras in the image modality, missing cameras, conditioning-only cameras, horizons in seconds,
and one-camera checkpoints written before any of it."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from conftest import TASKS, observation, randomize, tiny_config, tiny_features, tiny_stats, train_batch
from lerobot.configs.types import FeatureType, PolicyFeature
from safetensors.torch import load_file

from lerobot_pad import PadConfig, PadPolicy
from lerobot_pad.features import camera_is_pad

WRIST = "observation.images.wrist"
FIXTURE = Path(__file__).parent / "data" / "one_camera_pad.safetensors"  # written by data/make_one_camera_pad.py


def two_camera_policy(**overrides) -> PadPolicy:
    inputs, outputs = tiny_features()
    inputs[WRIST] = PolicyFeature(FeatureType.VISUAL, (3, 24, 24))
    config = tiny_config(input_features=inputs, output_features=outputs, **overrides)
    policy = randomize(PadPolicy(config, dataset_stats=tiny_stats()), std=0.05).eval()
    return policy


def two_camera_observation(seed: int = 1) -> dict:
    obs = observation(tiny_config(), seed=seed)
    obs[WRIST] = torch.rand(2, 3, 24, 24, generator=torch.Generator().manual_seed(seed + 100))
    return obs


def predict(policy: PadPolicy, batch: dict, seed: int = 0):
    torch.manual_seed(seed)
    return policy.predict(batch)


def loss(policy: PadPolicy, batch: dict, seed: int = 0) -> float:
    torch.manual_seed(seed)
    return float(policy.forward(batch)[0].detach())


def two_camera_batch(policy: PadPolicy) -> dict:
    batch = train_batch(policy.config)
    batch[WRIST] = torch.rand_like(batch["observation.image"])
    return batch


def test_a_one_camera_checkpoint_predicts_what_it_predicted_before_several_cameras():
    tensors = load_file(FIXTURE)
    inputs, outputs = tiny_features()
    config = PadConfig(
        input_features=inputs, output_features=outputs, device="cpu", model_size="tiny", depth=2, hidden_size=32,
        num_heads=2, patch_size=4, image_size=16, n_future_frames=2, frame_interval=2, num_inference_steps=3,
        prediction_type="sample", pose_keypoints=2, solver="ddim", ema_decay=0.0, n_action_steps=1,
    )
    policy = PadPolicy(config).eval()
    weights = {k.removeprefix("model."): v for k, v in tensors.items() if k.startswith("model.")}
    policy.model.load_state_dict(weights, strict=True)  # no camera embedding: the same tensors as before
    batch = {"observation.image": tensors["batch.image"], "observation.state": tensors["batch.state"],
             "task": ["pick", "place"]}
    prediction = predict(policy, batch, seed=2)
    torch.testing.assert_close(prediction.poses, tensors["expected.poses"], atol=1e-5, rtol=1e-4)
    torch.testing.assert_close(prediction.image_latents, tensors["expected.image_latents"], atol=1e-5, rtol=1e-4)


def test_two_cameras_reach_the_model_and_are_told_apart():
    policy = two_camera_policy()
    assert policy.config.camera_keys == ["observation.image", WRIST]
    obs = two_camera_observation()
    first = predict(policy, obs)
    s = policy.spec
    assert first.image_latents.shape == (2, s.n_future, s.latent_channels, s.latent_size, 2 * s.latent_size)
    assert policy.decode_frames(first).shape == (2, s.n_future, 3, 16, 32)
    other_wrist = dict(obs, **{WRIST: torch.rand(2, 3, 24, 24)})
    assert not torch.allclose(predict(policy, other_wrist).poses, first.poses)
    with pytest.raises(KeyError, match=r"cameras \['observation.images.wrist'\]"):
        policy.predict({k: v for k, v in obs.items() if k != WRIST})


def test_a_missing_camera_is_masked_not_zero_filled():
    policy = two_camera_policy()
    obs = two_camera_observation()
    flagged = dict(obs, **{camera_is_pad(WRIST): torch.tensor([[True], [False]])})
    base = predict(policy, flagged)
    changed = dict(flagged, **{WRIST: torch.rand(2, 3, 24, 24)})
    after = predict(policy, changed)
    torch.testing.assert_close(after.poses[0], base.poses[0])  # the missing camera's pixels are not seen
    assert not torch.allclose(after.poses[1], base.poses[1])  # the present one's are
    zero_filled = dict(obs, **{WRIST: torch.zeros(2, 3, 24, 24)})
    assert not torch.allclose(predict(policy, zero_filled).poses[0], base.poses[0])

    policy.train()
    batch = two_camera_batch(policy)
    batch[camera_is_pad(WRIST)] = torch.ones(4, 1, dtype=torch.bool)
    other_future = dict(batch, **{WRIST: torch.rand_like(batch[WRIST])})
    assert loss(policy, other_future) == pytest.approx(loss(policy, batch), rel=1e-6)  # no loss on filler
    batch[camera_is_pad(WRIST)] = torch.zeros(4, 1, dtype=torch.bool)
    other_future[camera_is_pad(WRIST)] = batch[camera_is_pad(WRIST)]
    assert loss(policy, other_future) != pytest.approx(loss(policy, batch), rel=1e-6)


def test_a_conditioning_camera_is_seen_but_not_predicted():
    policy = two_camera_policy(predicted_cameras=["observation.image"])
    obs = two_camera_observation()
    first = predict(policy, obs)
    s = policy.spec
    assert first.image_latents.shape == (2, s.n_future, s.latent_channels, s.latent_size, s.latent_size)
    assert not torch.allclose(predict(policy, dict(obs, **{WRIST: torch.rand(2, 3, 24, 24)})).poses, first.poses)
    policy.train()
    batch = two_camera_batch(policy)
    future = batch[WRIST].clone()
    future[:, 1:] = torch.rand_like(future[:, 1:])  # the wrist's future frames: neither fed nor learned
    assert loss(policy, dict(batch, **{WRIST: future})) == pytest.approx(loss(policy, batch), rel=1e-6)


@pytest.mark.parametrize(("fps", "interval", "horizon"), [(5, 1, 3), (30, 3, 15), (80, 8, 40)])
def test_horizons_in_seconds_are_frames_at_the_dataset_rate(fps, interval, horizon):
    config = tiny_config(n_future_frames=3, frame_interval_s=0.1, action_horizon_s=0.5, latent_cache="off")
    assert config.seconds_pending
    with pytest.raises(ValueError, match="--policy.fps"):
        _ = config.observation_delta_indices  # LeRobot asks before it opens the dataset for the policy
    config.use_fps(fps)
    assert (config.frame_interval, config.action_horizon) == (interval, horizon)
    assert config.observation_delta_indices == [0, interval, 2 * interval, 3 * interval]
    assert config.action_delta_indices == list(range(horizon))
    given = tiny_config(n_future_frames=3, frame_interval_s=0.1, fps=fps)  # by hand; the horizon follows it
    assert (given.frame_interval, given.action_horizon) == (interval, 3 * interval)


def test_a_policy_built_on_a_dataset_counts_its_seconds_at_the_dataset_rate(toy_dataset_root):
    from conftest import config_for_dataset
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    meta = LeRobotDatasetMetadata("local/pad_toy", root=toy_dataset_root)  # 10 fps
    config = config_for_dataset(meta.features, model_size="tiny", depth=1, hidden_size=32, num_heads=2,
                                patch_size=4, image_size=16, frame_interval_s=0.3)
    policy = PadPolicy(config, dataset_stats=meta.stats, dataset_meta=meta)
    assert (policy.config.fps, policy.config.frame_interval, policy.config.action_horizon) == (10, 3, 9)
    assert policy.pose_shape == (9, 2)
    with pytest.raises(ValueError, match="frame rate"):
        PadPolicy(tiny_config(frame_interval_s=0.3))  # no dataset, no fps: the frames are not known
    assert TASKS


def test_the_camera_embedding_tells_two_identical_views_apart():
    """Two cameras showing the same picture, with the same noise: without the camera embedding the DiT is
    symmetric in them and predicts the same for both; with it, not."""
    from lerobot_pad.model.dit import IMAGE, POSE, Modality

    policy = two_camera_policy()
    s, model = policy.spec, policy.model
    h = s.latent_size
    one_noisy = torch.randn(2, s.n_future * s.latent_channels, h, h)
    one_now = torch.randn(2, s.latent_channels, h, h)
    x = {IMAGE: Modality(one_noisy.repeat(1, 1, 1, 2), one_now.repeat(1, 1, 1, 2), torch.ones(2)),
         POSE: Modality(torch.randn(2, s.pose_target_dim), torch.randn(2, s.pose_current_dim), torch.ones(2))}
    t, text = torch.tensor([10, 500]), torch.randn(2, s.text_dim)
    with torch.no_grad():
        apart = model(x, t, text)[IMAGE]
        model.camera_embed.zero_()
        alike = model(x, t, text)[IMAGE]
    torch.testing.assert_close(alike[..., :h], alike[..., h:])
    assert not torch.allclose(apart[..., :h], apart[..., h:], atol=1e-4)


def test_a_random_shift_moves_each_camera_within_its_own_picture():
    policy = two_camera_policy(random_shift=2, image_size=16).train()
    batch = two_camera_batch(policy)
    batch["observation.image"] = torch.zeros_like(batch["observation.image"])  # latents -1
    batch[WRIST] = torch.ones_like(batch[WRIST])  # latents +1
    torch.manual_seed(0)
    sample = policy.inputs.randomly_shifted(policy.inputs.sample_latents(batch))
    h = policy.spec.latent_size
    assert torch.all(sample.image[..., :h] == -1) and torch.all(sample.image[..., h:] == 1)  # no pixel crossed
    stripes = torch.zeros_like(batch[WRIST])
    stripes[..., ::2] = 1  # the wrist picture moves (its own offset)
    batch[WRIST] = stripes
    torch.manual_seed(0)
    moved = policy.inputs.randomly_shifted(policy.inputs.sample_latents(batch)).image[..., h:]
    assert not torch.equal(moved, policy.inputs.sample_latents(batch).image[..., h:])


def test_a_sample_without_its_predicted_cameras_has_no_image_loss():
    policy = two_camera_policy(predicted_cameras=[WRIST]).train()
    batch = two_camera_batch(policy)
    batch[camera_is_pad(WRIST)] = torch.tensor([[True], [True], [False], [False]])
    current, present, text, clean = policy.inputs.training(batch, shift=False)
    torch.manual_seed(0)
    terms = policy.diffusion.compute_loss(clean, current, present, text)
    assert terms.present["image"].tolist() == [0.0, 0.0, 1.0, 1.0]  # the image mean is over the last two
    assert terms.per_sample["image"][:2].abs().sum() == 0 and (terms.per_sample["image"][2:] > 0).all()
