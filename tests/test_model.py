"""The joint DiT and the policy's training / sampling maths, on tiny random models."""

from __future__ import annotations

import pytest
import torch
from conftest import observation, randomize, train_batch

from lerobot_pad.features import EXTRA_IS_PAD, POSE_IS_PAD
from lerobot_pad.model.dit import EXTRA, IMAGE, POSE, Modality


def _model_inputs(policy, batch_size=3, seed=0) -> dict:
    """{"x": the modality bundle, "timesteps", "text"}: keyword arguments of JointDiT.forward."""
    s = policy.spec
    g = torch.Generator().manual_seed(seed)

    def image_like(channels, size):
        noisy = torch.randn(batch_size, s.n_future * channels, size, size, generator=g)
        return Modality(noisy, torch.randn(batch_size, channels, size, size, generator=g), torch.ones(batch_size))

    x = {
        IMAGE: image_like(s.latent_channels, s.latent_size),
        POSE: Modality(
            torch.randn(batch_size, s.pose_target_dim, generator=g),
            torch.randn(batch_size, s.pose_current_dim, generator=g),
            torch.ones(batch_size),
        ),
    }
    if s.extra_channels:
        x[EXTRA] = image_like(s.extra_channels, s.extra_size)
    return dict(
        x=x,
        timesteps=torch.randint(0, 1000, (batch_size,), generator=g),
        text=torch.randn(batch_size, s.text_dim, generator=g),
    )


def _changed(inputs: dict, name: str, **fields) -> dict:
    """A copy of `inputs` with some fields of one modality replaced."""
    x = dict(inputs["x"])
    m = x[name]
    x[name] = Modality(**{"noisy": m.noisy, "current": m.current, "present": m.present, **fields})
    return dict(inputs, x=x)


def test_shapes_of_every_modality(make_policy):
    policy = randomize(make_policy(extra=True))
    c, s = policy.config, policy.spec
    assert s.image_tokens == (16 // 4) ** 2 and s.extra_tokens == (16 // 8) ** 2
    assert s.num_tokens == s.image_tokens + 1 + s.extra_tokens
    inputs = _model_inputs(policy)
    out = policy.model(**inputs)
    assert out[IMAGE].shape == inputs["x"][IMAGE].noisy.shape == (3, c.n_future_frames * 3, 16, 16)
    assert out[POSE].shape == inputs["x"][POSE].noisy.shape == (3, c.action_horizon * c.action_dim)
    assert out[EXTRA].shape == inputs["x"][EXTRA].noisy.shape == (3, c.n_future_frames * 1, 16, 16)

    prediction = policy.predict(observation(c, batch_size=2))
    assert prediction.poses.shape == (2, c.action_horizon, c.action_dim)
    assert prediction.image_latents.shape == (2, c.n_future_frames, 3, 16, 16)
    assert prediction.extra_latents.shape == (2, c.n_future_frames, 1, 16, 16)
    frames = policy.decode_frames(prediction)
    assert frames.shape == (2, c.n_future_frames, 3, 16, 16)
    assert frames.min() >= 0 and frames.max() <= 1


class _Recorder(torch.nn.Module):
    """Wraps the DiT and keeps the bundle it was called with."""

    def __init__(self, model):
        super().__init__()
        self.inner, self.calls = model, []

    def forward(self, x, timesteps, text, pose_timesteps=None):
        self.calls.append((x, timesteps, text))
        return self.inner(x, timesteps, text)


def test_state_targets_are_the_future_states(make_policy):
    """pose_target=state: the pose token denoises observation.state at the k future frames, not the action."""
    policy = make_policy(pose_target="state", executor="pose_controller", prediction_type="sample")
    c = policy.config
    assert policy.spec.pose_target_dim == c.n_future_frames * c.state_dim
    batch = train_batch(c)
    dit = policy.model
    policy.diffusion.model = recorder = _Recorder(dit)
    loss, info = policy.forward(batch)
    assert torch.isfinite(loss) and {"image_loss", "pose_loss"} <= set(info)
    (x, _, _), = recorder.calls
    torch.testing.assert_close(x[POSE].current, batch["observation.state"][:, 0])  # now = the first row
    # With sample prediction the loss target is the clean value: a model returning the future states
    # (and the future latents) has zero pose loss.
    future_states = batch["observation.state"][:, 1:].flatten(1)
    future_images = batch["observation.image"][:, 1:]
    latents = torch.nn.functional.interpolate(future_images.flatten(0, 1), size=16, mode="bilinear", antialias=True)
    latents = (latents * 2 - 1).view(4, -1, 16, 16)
    policy.diffusion.model = _KnowsTheAnswer(latents, future_states)
    _, info = policy.forward(batch)
    assert info["pose_loss"] == pytest.approx(0.0, abs=1e-10) and info["image_loss"] < 1e-4
    policy.diffusion.model = _KnowsTheAnswer(latents, batch["observation.state"][:, :-1].flatten(1))
    assert policy.forward(batch)[1]["pose_loss"] > 1e-3  # the states one frame earlier: not the target
    policy.diffusion.model = dit
    assert policy.predict(observation(c)).poses.shape == (2, c.n_future_frames, c.state_dim)


def test_epsilon_target_is_the_added_noise(make_policy):
    """The loss of epsilon prediction, against an independent computation of DDPM's forward process."""
    policy = make_policy()
    batch = train_batch(policy.config)
    policy.diffusion.model = recorder = _Recorder(policy.model)
    torch.manual_seed(5)
    _, info = policy.forward(batch)
    (x, t, _), = recorder.calls
    clean = batch["action"].flatten(1)
    betas = torch.linspace(1e-4, 0.02, 1000, dtype=torch.float64)
    alpha_bar = torch.cumprod(1 - betas, 0)[t].float()[:, None]
    noise = (x[POSE].noisy - alpha_bar.sqrt() * clean) / (1 - alpha_bar).sqrt()  # x_t = sqrt(a) x0 + sqrt(1-a) eps
    assert noise.std().item() == pytest.approx(1.0, abs=0.35)  # it is the standard noise that was added
    out = policy.model(x, t, recorder.calls[0][2])
    expected = (out[POSE] - noise).pow(2).mean().item()
    assert info["pose_loss"] == pytest.approx(expected, rel=1e-4)


@pytest.mark.parametrize("name", ["text", "current_image", "current_pose"])
def test_each_condition_changes_the_denoiser_output(make_policy, name):
    policy = randomize(make_policy()).eval()
    inputs = _model_inputs(policy)
    base = policy.model(**inputs)
    if name == "text":
        changed = dict(inputs, text=inputs["text"] + 1.0)
    elif name == "current_image":
        changed = _changed(inputs, IMAGE, current=inputs["x"][IMAGE].current * -1)
    else:
        changed = _changed(inputs, POSE, current=inputs["x"][POSE].current + 2.0)
    out = policy.model(**changed)
    assert (out[POSE] - base[POSE]).abs().max() > 1e-4
    if name != "current_pose":  # the authors' mask: image tokens do not see the pose token
        assert (out[IMAGE] - base[IMAGE]).abs().max() > 1e-4


@pytest.mark.parametrize("image_attends", [False, True])
def test_attention_mask_blocks_missing_pose(make_policy, image_attends):
    """Changing a padded pose token's values changes no output; a present one does (control)."""
    policy = randomize(make_policy(image_attends_to_other_modalities=image_attends)).eval()
    inputs = _changed(_model_inputs(policy), POSE, present=torch.tensor([1.0, 0.0, 1.0]))
    base = policy.model(**inputs)
    pose = inputs["x"][POSE]
    out = policy.model(**_changed(inputs, POSE, noisy=pose.noisy + 5.0, current=pose.current - 3.0))
    torch.testing.assert_close(out[IMAGE][1], base[IMAGE][1], rtol=0, atol=1e-6)
    if image_attends:  # the control: a present pose token does reach the image tokens
        assert (out[IMAGE][0] - base[IMAGE][0]).abs().max() > 1e-4
    else:  # the authors' static mask: image tokens never see the pose token
        torch.testing.assert_close(out[IMAGE][0], base[IMAGE][0], rtol=0, atol=1e-6)
    assert (out[POSE][1] - base[POSE][1]).abs().max() > 1e-4  # the padded token's own output is discarded


def test_attention_mask_blocks_missing_extra(make_policy):
    policy = randomize(make_policy(extra=True)).eval()
    inputs = _changed(_model_inputs(policy), EXTRA, present=torch.tensor([1.0, 0.0, 1.0]))
    base = policy.model(**inputs)
    extra = inputs["x"][EXTRA]
    out = policy.model(**_changed(inputs, EXTRA, noisy=extra.noisy * -2, current=extra.current + 1))
    torch.testing.assert_close(out[POSE][1], base[POSE][1], rtol=0, atol=1e-6)
    assert (out[POSE][0] - base[POSE][0]).abs().max() > 1e-4  # pose tokens see a present depth map


def test_video_only_samples_do_not_reach_other_samples(make_policy):
    """In a mixed batch, a video-only sample's pose token influences nothing, and samples never see each
    other: changing one sample changes no other sample's outputs."""
    policy = randomize(make_policy(image_attends_to_other_modalities=True)).eval()
    inputs = _changed(_model_inputs(policy), POSE, present=torch.tensor([0.0, 1.0, 1.0]))
    base = policy.model(**inputs)
    image = inputs["x"][IMAGE]
    noisy = image.noisy.clone()
    noisy[0] += 3.0
    out = policy.model(**_changed(inputs, IMAGE, noisy=noisy))
    for name in (IMAGE, POSE):
        torch.testing.assert_close(out[name][1:], base[name][1:], rtol=0, atol=1e-6)
    assert (out[IMAGE][0] - base[IMAGE][0]).abs().max() > 1e-4


def test_missing_modalities_drop_their_loss_and_gradient(make_policy):
    policy = randomize(make_policy(extra=True))
    batch = train_batch(policy.config)
    batch[POSE_IS_PAD] = torch.ones(4, 1, dtype=torch.bool)  # as LeRobot's dataloader gives a (1,) feature
    batch[EXTRA_IS_PAD] = torch.tensor([[False], [True], [False], [True]])
    loss, info = policy.forward(batch)
    assert info["pose_loss"] == 0.0 and info["image_loss"] > 0 and info["extra_loss"] > 0
    loss.backward()
    assert policy.model.pose_head.linear.weight.grad.abs().max() == 0
    assert policy.model.image_head.linear.weight.grad.abs().max() > 0


def test_per_sample_losses_are_divided_like_the_mean(make_policy):
    """reduction="none": each sample's loss, weighted and divided like the mean, so that their batch mean
    is the mean loss, and video-only samples carry no pose loss."""
    policy = randomize(make_policy(extra=True))
    batch = train_batch(policy.config)
    batch[POSE_IS_PAD] = torch.tensor([[True], [False], [False], [True]])
    torch.manual_seed(3)
    per_sample, _ = policy.forward(batch, reduction="none")
    torch.manual_seed(3)
    mean, info = policy.forward(batch)
    assert per_sample.shape == (4,)
    torch.testing.assert_close(per_sample.mean(), mean)
    # The image and extra losses alone (their weights 1) for the video-only samples 0 and 3.
    policy.config.pose_loss_weight_start = policy.config.pose_loss_weight_end = 0.0
    torch.manual_seed(3)
    no_pose, _ = policy.forward(batch, reduction="none")
    torch.testing.assert_close(no_pose[[0, 3]], per_sample[[0, 3]])
    assert (per_sample[[1, 2]] > no_pose[[1, 2]]).all()


def test_batch_without_extra_key_treats_it_as_missing(make_policy):
    """Bug: a configured extra modality whose key the batch lacks raised KeyError in training."""
    policy = randomize(make_policy(extra=True))
    batch = train_batch(policy.config)
    depth = batch.pop("observation.depth")
    assert depth.shape[2] == 1
    loss, info = policy.forward(batch)
    assert torch.isfinite(loss) and info["extra_loss"] == 0.0 and info["image_loss"] > 0
    loss.backward()
    assert policy.model.extra_head.linear.weight.grad.abs().max() == 0
    policy.predict(observation(policy.config))  # execution without depth pads it too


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

    def forward(self, x, timesteps, text, pose_timesteps=None):
        return {name: 0.9 * m.noisy for name, m in x.items()}


@pytest.mark.parametrize("clip", [True, False])
def test_sampling_with_an_imperfect_denoiser_stays_in_range_when_clipped(make_policy, clip):
    policy = make_policy(clip_sample=clip, num_inference_steps=20)
    policy.diffusion.model = _ShrunkIdentity()
    torch.manual_seed(0)
    prediction = policy.predict(observation(policy.config))
    largest = max(prediction.image_latents.abs().max().item(), prediction.poses.abs().max().item())
    if clip:  # pixel latents and MIN_MAX poses live in [-1, 1]; the last step adds ~1% noise direction
        assert largest < 1.05
    else:  # x0 = (x - sqrt(1 - a) eps) / sqrt(a) amplifies the 10% error by up to 1 / sqrt(a) ~ 160
        assert largest > 2


def test_only_bounded_modalities_are_clipped(make_policy):  # SD-VAE latents: tests/test_encoders.py
    policy = make_policy()
    assert policy.diffusion.clip[IMAGE] and policy.diffusion.clip[POSE]
    mean_std = make_policy(normalization_mapping={"VISUAL": "IDENTITY", "STATE": "MEAN_STD", "ACTION": "MEAN_STD"})
    assert not mean_std.diffusion.clip[POSE]  # unbounded normalisation: no clip


class _KnowsTheAnswer(torch.nn.Module):
    """A clean-sample denoiser that always returns the same latents and poses."""

    def __init__(self, images: torch.Tensor, poses: torch.Tensor):
        super().__init__()
        self.images, self.poses = images, poses

    def forward(self, x, timesteps, text, pose_timesteps=None):
        return {IMAGE: self.images.expand_as(x[IMAGE].noisy), POSE: self.poses.expand_as(x[POSE].noisy)}


def test_sample_prediction_targets_the_clean_values_and_samples_them(make_policy):
    policy = make_policy(prediction_type="sample", num_inference_steps=10)
    assert policy.diffusion.noise_scheduler.config.prediction_type == "sample"
    batch = train_batch(policy.config)
    # The loss compares the output with the clean targets: a model returning exactly them has zero loss.
    images = policy.encoders.image.encode(batch["observation.image"][:, 1:].flatten(0, 1)).view(4, -1, 16, 16)
    poses = batch["action"].flatten(1)
    policy.diffusion.model = _KnowsTheAnswer(images, poses)
    policy.config.pose_loss_weight_start = 1.0
    loss, info = policy.forward(batch)
    assert loss.item() == pytest.approx(0.0, abs=1e-10) and info["image_loss"] == pytest.approx(0.0, abs=1e-10)
    # DDIM with x0 predictions lands on the predicted clean sample (up to the last step's noise).
    policy.diffusion.model = _KnowsTheAnswer(images[:1] * 0.5, poses[:1] * 0.5)
    prediction = policy.predict(observation(policy.config, batch_size=1))
    torch.testing.assert_close(prediction.poses.flatten(1), poses[:1] * 0.5, atol=0.05, rtol=0)
    torch.testing.assert_close(prediction.image_latents.flatten(1, 2), images[:1] * 0.5, atol=0.05, rtol=0)
    with pytest.raises(ValueError, match="prediction_type"):
        make_policy(prediction_type="x0")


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


def test_the_door_decides_once_whether_a_batch_holds_the_k_plus_1_rows(make_policy):
    from lerobot_pad.inputs import Rows

    policy = make_policy()
    batch, obs = train_batch(policy.config), observation(policy.config)
    assert policy.inputs.rows(batch) == Rows(frames=True, chunk=True)
    assert policy.inputs.rows(obs) == Rows(frames=False, chunk=False)
    torch.testing.assert_close(policy.inputs.current_pose(batch), batch["observation.state"][:, 0])
    with pytest.raises(ValueError, match="k\\+1 rows of every observation key"):  # the state disagrees
        policy.inputs.rows(dict(batch, **{"observation.state": batch["observation.state"][:, 0]}))
    with pytest.raises(ValueError, match="should each be"):
        policy.inputs.rows(dict(batch, **{"observation.image": batch["observation.image"][:, :, None]}))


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


@pytest.mark.parametrize("latent_cache", ["off", "auto"])
@pytest.mark.parametrize("pose_target", ["action", "state"])
def test_dataset_frames_train_both_pose_targets(toy_dataset_root, pose_target, latent_cache):
    """What LeRobot's make_dataset loads for each target trains the policy: action targets get the action
    chunk, state targets only the current action (no action sequence, so no extra image decodes). With the
    latent cache ("auto", on for pixels) LeRobot loads only the current frame, state and action; the policy
    (built with the dataset's metadata, as make_policy builds it) takes the k+1 latents and the future
    states or the action chunk from it."""
    from conftest import tiny_config
    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata

    from lerobot_pad import PadPolicy
    from lerobot_pad.compat import dataset_to_policy_features
    from lerobot_pad.datasets.toy import TOY_REPO_ID

    meta = LeRobotDatasetMetadata(TOY_REPO_ID, root=toy_dataset_root)
    features = dataset_to_policy_features(meta.features)
    config = tiny_config(
        pose_target=pose_target,  # executor: the one that fits (training needs none)
        input_features={k: v for k, v in features.items() if k.startswith("observation")},
        output_features={"action": features["action"]},
        latent_cache=latent_cache,
    )
    dataset = LeRobotDataset(TOY_REPO_ID, root=toy_dataset_root, delta_timestamps=resolve_delta_timestamps(config, meta))
    batch = next(iter(torch.utils.data.DataLoader(dataset, batch_size=4)))
    k, a = config.n_future_frames, config.action_dim
    frames = (4, k + 1) if latent_cache == "off" else (4, 3)
    assert batch["observation.image"].shape[:2] == frames
    chunk = pose_target == "action" and latent_cache == "off"  # with the cache, the policy reads the chunk
    assert batch["action"].shape == ((4, config.action_horizon, a) if chunk else (4, a))
    policy = PadPolicy(config, dataset_stats=meta.stats, dataset_meta=meta if latent_cache == "auto" else None)
    loss, info = policy.forward(batch)
    assert torch.isfinite(loss) and info["pose_loss"] > 0


def test_depth_tokens_of_the_paper_are_16_and_share_the_image_positions():
    """The paper's depth: 32x32x1 at patch 8 -> 16 tokens; each takes the position of the image patch at
    its top-left corner (image latent 32x32 at patch 2: a 16x16 grid, every 4th row and column)."""
    from lerobot_pad.model.dit import JointDiT, JointDiTSpec

    spec = JointDiTSpec(depth=1, hidden_size=64, num_heads=2, mlp_ratio=1.0, n_future=3, latent_channels=4,
                        latent_size=32, patch_size=2, pose_current_dim=4, pose_target_dim=12, text_dim=8,
                        extra_channels=1, extra_size=32, extra_patch_size=8)
    model = JointDiT(spec)
    assert spec.extra_tokens == 16 and spec.num_tokens == 256 + 1 + 16
    image_pos = model.image_embed.pos[0].view(16, 16, 64)
    extra_pos = model.extra_embed.pos[0].view(4, 4, 64)
    torch.testing.assert_close(extra_pos, image_pos[::4, ::4])
    assert not torch.equal(extra_pos[0, 1], extra_pos[1, 0])  # rows and columns differ


def test_collected_depth_is_one_channel_to_the_model():
    """The collector stores depth as 3 equal channels (LeRobot stores no 1-channel image): PAD denoises one,
    and ignores the other two."""
    from conftest import tiny_config, tiny_features, tiny_stats
    from lerobot.configs.types import FeatureType, PolicyFeature

    from lerobot_pad import PadPolicy
    from lerobot_pad.features import DEPTH

    inputs, outputs = tiny_features()
    inputs[DEPTH] = PolicyFeature(FeatureType.VISUAL, (3, 24, 24))
    config = tiny_config(input_features=inputs, output_features=outputs, extra_feature=DEPTH, extra_size=16,
                         extra_patch_size=8)
    assert config.camera_key == "observation.image" and config.extra_channels == 1
    policy = randomize(PadPolicy(config, dataset_stats=tiny_stats()))
    batch = train_batch(config)
    torch.manual_seed(0)
    loss, info = policy.forward(batch)
    assert info["extra_loss"] > 0
    batch[DEPTH][:, :, 1:] = torch.rand_like(batch[DEPTH][:, :, 1:])  # the copies carry nothing
    torch.manual_seed(0)
    assert policy.forward(batch)[0].item() == pytest.approx(loss.item(), rel=1e-6)
    assert policy.predict(observation(config)).extra_latents.shape[2] == 1
