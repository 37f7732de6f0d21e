"""The joint DiT and the policy's training / sampling maths, on tiny random models."""

from __future__ import annotations

import pytest
import torch

from conftest import observation, randomize, train_batch
from lerobot_pad.modeling_pad import EXTRA_PRESENT, POSE_PRESENT


def _model_inputs(policy, batch_size=3, seed=0):
    s = policy.spec
    g = torch.Generator().manual_seed(seed)
    return dict(
        noisy_images=torch.randn(batch_size, s.n_future * s.latent_channels, s.latent_size, s.latent_size, generator=g),
        current_image=torch.randn(batch_size, s.latent_channels, s.latent_size, s.latent_size, generator=g),
        noisy_poses=torch.randn(batch_size, s.pose_target_dim, generator=g),
        current_pose=torch.randn(batch_size, s.pose_current_dim, generator=g),
        timesteps=torch.randint(0, 1000, (batch_size,), generator=g),
        text=torch.randn(batch_size, s.text_dim, generator=g),
        pose_present=torch.ones(batch_size),
        noisy_extra=torch.randn(batch_size, s.n_future * s.extra_channels, s.extra_size, s.extra_size, generator=g)
        if s.extra_channels
        else None,
        current_extra=torch.randn(batch_size, s.extra_channels, s.extra_size, s.extra_size, generator=g)
        if s.extra_channels
        else None,
        extra_present=torch.ones(batch_size) if s.extra_channels else None,
    )


def test_shapes_of_every_modality(make_policy):
    policy = randomize(make_policy(extra=True))
    c, s = policy.config, policy.spec
    assert s.image_tokens == (16 // 4) ** 2 and s.extra_tokens == (16 // 8) ** 2
    assert s.num_tokens == s.image_tokens + 1 + s.extra_tokens
    inputs = _model_inputs(policy)
    eps_images, eps_poses, eps_extra = policy.model(**inputs)
    assert eps_images.shape == inputs["noisy_images"].shape == (3, c.n_future_frames * 3, 16, 16)
    assert eps_poses.shape == inputs["noisy_poses"].shape == (3, c.action_horizon * c.action_dim)
    assert eps_extra.shape == inputs["noisy_extra"].shape == (3, c.n_future_frames * 1, 16, 16)

    prediction = policy.predict(observation(c, batch_size=2))
    assert prediction.poses.shape == (2, c.action_horizon, c.action_dim)
    assert prediction.image_latents.shape == (2, c.n_future_frames, 3, 16, 16)
    assert prediction.extra_latents is None or prediction.extra_latents.shape == (2, c.n_future_frames, 1, 16, 16)
    frames = policy.decode_frames(prediction)
    assert frames.shape == (2, c.n_future_frames, 3, 16, 16)
    assert 0 <= frames.min() and frames.max() <= 1


def test_state_targets_predict_future_states(make_policy):
    policy = make_policy(pose_target="state")
    c = policy.config
    assert policy.spec.pose_target_dim == c.n_future_frames * c.state_dim
    loss, info = policy.forward(train_batch(c))
    assert torch.isfinite(loss) and {"image_loss", "pose_loss"} <= set(info)
    assert policy.predict(observation(c)).poses.shape == (2, c.n_future_frames, c.state_dim)


@pytest.mark.parametrize("image_attends", [False, True])
def test_attention_mask_blocks_missing_pose(make_policy, image_attends):
    """Changing a padded pose token's values changes no output; a present one does (control)."""
    policy = randomize(make_policy(image_attends_to_other_modalities=image_attends)).eval()
    inputs = _model_inputs(policy)
    inputs["pose_present"] = torch.tensor([1.0, 0.0, 1.0])
    base_images, base_poses, _ = policy.model(**inputs)
    changed = dict(inputs, noisy_poses=inputs["noisy_poses"] + 5.0, current_pose=inputs["current_pose"] - 3.0)
    images, poses, _ = policy.model(**changed)
    torch.testing.assert_close(images[1], base_images[1], rtol=0, atol=1e-6)
    if image_attends:  # the control: a present pose token does reach the image tokens
        assert (images[0] - base_images[0]).abs().max() > 1e-4
    else:  # the authors' static mask: image tokens never see the pose token
        torch.testing.assert_close(images[0], base_images[0], rtol=0, atol=1e-6)
    assert (poses[1] - base_poses[1]).abs().max() > 1e-4  # the padded token's own output is discarded


def test_attention_mask_blocks_missing_extra(make_policy):
    policy = randomize(make_policy(extra=True)).eval()
    inputs = _model_inputs(policy)
    inputs["extra_present"] = torch.tensor([1.0, 0.0, 1.0])
    _, base_poses, _ = policy.model(**inputs)
    changed = dict(inputs, noisy_extra=inputs["noisy_extra"] * -2, current_extra=inputs["current_extra"] + 1)
    _, poses, _ = policy.model(**changed)
    torch.testing.assert_close(poses[1], base_poses[1], rtol=0, atol=1e-6)
    assert (poses[0] - base_poses[0]).abs().max() > 1e-4  # pose tokens see a present depth map


def test_missing_modalities_drop_their_loss_and_gradient(make_policy):
    policy = randomize(make_policy(extra=True))
    batch = train_batch(policy.config)
    batch[POSE_PRESENT] = torch.zeros(4, dtype=torch.bool)
    batch[EXTRA_PRESENT] = torch.tensor([True, False, True, False])
    loss, info = policy.forward(batch)
    assert info["pose_loss"] == 0.0 and info["image_loss"] > 0 and info["extra_loss"] > 0
    loss.backward()
    assert policy.model.pose_head.linear.weight.grad.abs().max() == 0
    assert policy.model.image_head.linear.weight.grad.abs().max() > 0

    per_sample, _ = policy.forward(batch, reduction="none")
    assert per_sample.shape == (4,)


def test_batch_without_extra_key_treats_it_as_missing(make_policy):
    policy = make_policy(extra=True)
    batch = train_batch(policy.config)
    depth = batch.pop("observation.depth")
    assert depth.shape[2] == 1
    with pytest.raises(KeyError):  # training targets need the key ...
        policy.forward(batch)
    policy.predict(observation(policy.config))  # ... execution without depth pads it


def test_loss_falls_when_overfitting_one_batch(make_policy):
    torch.manual_seed(0)
    policy = make_policy()
    batch = train_batch(policy.config, batch_size=8)
    optimizer = torch.optim.AdamW(policy.get_optim_params(), lr=3e-3)

    def mean_loss(n=8):
        with torch.no_grad():
            torch.manual_seed(123)
            return sum(policy.forward(batch)[0].item() for _ in range(n)) / n

    before = mean_loss()
    for _ in range(150):
        loss, _ = policy.forward(batch)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        policy.update()
    after = mean_loss()
    assert after < 0.5 * before, (before, after)


def test_loss_weight_ramp(make_policy):
    policy = make_policy(
        pose_loss_weight_start=0.0, pose_loss_weight_end=2.0,
        extra_loss_weight_start=1.0, extra_loss_weight_end=3.0, loss_weight_ramp_steps=10, image_loss_weight=0.5,
    )
    assert policy.loss_weights() == (0.5, 0.0, 1.0)
    for _ in range(5):
        policy.update()
    assert policy.loss_weights() == pytest.approx((0.5, 1.0, 2.0))
    for _ in range(20):
        policy.update()
    assert policy.loss_weights() == pytest.approx((0.5, 2.0, 3.0))  # stays at the end value
    assert int(policy.optimizer_steps) == 25
    # The ramp reaches the loss: pose weight 0 at step 0 means the loss is the image loss alone.
    fresh = make_policy(pose_loss_weight_start=0.0, pose_loss_weight_end=2.0, image_loss_weight=1.0)
    torch.manual_seed(0)
    loss, info = fresh.forward(train_batch(fresh.config))
    assert loss.item() == pytest.approx(info["image_loss"], rel=1e-5)
    assert info["pose_loss_weight"] == 0.0


class _ShrunkIdentity(torch.nn.Module):
    """A denoiser that is 10% off at high noise (eps ~ x_t there), like an under-capacity DiT."""

    def forward(self, noisy_images, current_image, noisy_poses, *rest):
        return 0.9 * noisy_images, 0.9 * noisy_poses, None


@pytest.mark.parametrize("clip", [True, False])
def test_sampling_with_an_imperfect_denoiser_stays_in_range_when_clipped(make_policy, clip):
    policy = make_policy(clip_sample=clip, num_inference_steps=20)
    policy.model = _ShrunkIdentity()
    torch.manual_seed(0)
    prediction = policy.predict(observation(policy.config))
    largest = max(prediction.image_latents.abs().max().item(), prediction.poses.abs().max().item())
    if clip:  # pixel latents and MIN_MAX poses live in [-1, 1]; the last step adds ~1% noise direction
        assert largest < 1.05
    else:  # x0 = (x - sqrt(1 - a) eps) / sqrt(a) amplifies the 10% error by up to 1 / sqrt(a) ~ 160
        assert largest > 2


def test_only_bounded_modalities_are_clipped(make_policy):  # SD-VAE latents: tests/test_encoders.py
    policy = make_policy()
    assert policy.samplers["images"].config.clip_sample and policy.samplers["poses"].config.clip_sample
    mean_std = make_policy(normalization_mapping={"VISUAL": "IDENTITY", "STATE": "MEAN_STD", "ACTION": "MEAN_STD"})
    assert not mean_std.samplers["poses"].config.clip_sample  # unbounded normalisation: no clip


class _KnowsTheAnswer(torch.nn.Module):
    """A clean-sample denoiser that always returns the same latents and poses."""

    def __init__(self, images: torch.Tensor, poses: torch.Tensor):
        super().__init__()
        self.images, self.poses = images, poses

    def forward(self, noisy_images, current_image, noisy_poses, *rest):
        return self.images.expand_as(noisy_images), self.poses.expand_as(noisy_poses), None


def test_sample_prediction_targets_the_clean_values_and_samples_them(make_policy):
    policy = make_policy(prediction_type="sample", num_inference_steps=10)
    assert policy.noise_scheduler.config.prediction_type == "sample"
    assert all(s.config.prediction_type == "sample" for s in policy.samplers.values())
    batch = train_batch(policy.config)
    # The loss compares the output with the clean targets: a model returning exactly them has zero loss.
    images = policy._encode(policy.encoders.image, batch["observation.image"][:, 1:]).flatten(1, 2)
    poses = batch["action"].flatten(1)
    policy.model = _KnowsTheAnswer(images, poses)
    policy.config.pose_loss_weight_start = 1.0
    loss, info = policy.forward(batch)
    assert loss.item() == pytest.approx(0.0, abs=1e-10) and info["image_loss"] == pytest.approx(0.0, abs=1e-10)
    # DDIM with x0 predictions lands on the predicted clean sample (up to the last step's noise).
    policy.model = _KnowsTheAnswer(images[:1] * 0.5, poses[:1] * 0.5)
    prediction = policy.predict(observation(policy.config, batch_size=1))
    torch.testing.assert_close(prediction.poses.flatten(1), poses[:1] * 0.5, atol=0.05, rtol=0)
    torch.testing.assert_close(prediction.image_latents.flatten(1, 2), images[:1] * 0.5, atol=0.05, rtol=0)
    with pytest.raises(ValueError, match="prediction_type"):
        make_policy(prediction_type="v_prediction")


def test_select_action_queue_replans_every_n_action_steps(make_policy):
    policy = randomize(make_policy(n_action_steps=3))
    obs = observation(policy.config)
    calls = []
    original = policy.predict
    policy.predict = lambda batch, **kw: calls.append(1) or original(batch, **kw)
    torch.manual_seed(0)
    actions = [policy.select_action(obs) for _ in range(7)]
    assert all(a.shape == (2, policy.config.action_dim) for a in actions)
    assert len(calls) == 3  # steps 0, 3, 6
    chunk = policy.last_prediction.poses
    torch.testing.assert_close(actions[6], chunk[:, 0])
    policy.reset()
    policy.select_action(obs)
    assert len(calls) == 4  # reset clears the queue


def test_any_camera_resolution(make_policy):
    policy = make_policy()
    action = policy.select_action(observation(policy.config, image_hw=(60, 80)))
    assert action.shape == (2, policy.config.action_dim)


def test_same_instruction_is_embedded_once(make_policy):
    policy = make_policy()
    encoder = policy.encoders.text
    encoder._cache.clear()
    calls = []
    original = encoder._embed
    encoder._embed = lambda texts: calls.append(list(texts)) or original(texts)
    try:
        first = encoder(["open the door", "open the door", "close it"])
        again = encoder(["close it", "open the door"])
    finally:
        del encoder._embed
    assert calls == [["close it", "open the door"]]
    torch.testing.assert_close(again[1], first[0])
    assert not torch.allclose(first[0], first[2])


@pytest.mark.parametrize("pose_target", ["action", "state"])
def test_dataset_frames_train_both_pose_targets(toy_dataset_root, pose_target):
    """What LeRobot's make_dataset loads for each target trains the policy: action targets get the action
    chunk, state targets only the current action (no action sequence, so no extra image decodes)."""
    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata
    from lerobot.datasets.utils import dataset_to_policy_features

    from conftest import tiny_config
    from lerobot_pad import PadPolicy
    from lerobot_pad.datasets.toy import TOY_REPO_ID

    meta = LeRobotDatasetMetadata(TOY_REPO_ID, root=toy_dataset_root)
    features = dataset_to_policy_features(meta.features)
    config = tiny_config(
        pose_target=pose_target,  # executor: the action queue (the pose controller drives Meta-World only)
        input_features={k: v for k, v in features.items() if k.startswith("observation")},
        output_features={"action": features["action"]},
    )
    dataset = LeRobotDataset(TOY_REPO_ID, root=toy_dataset_root, delta_timestamps=resolve_delta_timestamps(config, meta))
    batch = next(iter(torch.utils.data.DataLoader(dataset, batch_size=4)))
    k, a = config.n_future_frames, config.action_dim
    assert batch["observation.image"].shape[:2] == (4, k + 1)
    assert batch["action"].shape == ((4, config.action_horizon, a) if pose_target == "action" else (4, a))
    policy = PadPolicy(config, dataset_stats=meta.stats)
    loss, info = policy.forward(batch)
    assert torch.isfinite(loss) and info["pose_loss"] > 0
