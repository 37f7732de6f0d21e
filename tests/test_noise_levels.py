"""Independent noise levels per modality, the four prediction modes and the choice of solver."""

from __future__ import annotations

import pytest
import torch
from conftest import observation, randomize, train_batch
from diffusers import DDIMScheduler, DPMSolverMultistepScheduler, UniPCMultistepScheduler
from lerobot.configs.policies import PreTrainedConfig

from lerobot_pad import PadPolicy
from lerobot_pad.diffusion import PREDICT_MODES
from lerobot_pad.model.dit import IMAGE, POSE


class _Recorder(torch.nn.Module):
    """Wraps a JointDiT and keeps what each call received."""

    def __init__(self, model):
        super().__init__()
        self.inner, self.calls = model, []

    @property
    def spec(self):
        return self.inner.spec

    def forward(self, x, timesteps, text, pose_timesteps=None):
        self.calls.append({"x": x, "t": timesteps.clone(), "pose_t": None if pose_timesteps is None else pose_timesteps.clone()})
        return self.inner(x, timesteps, text, pose_timesteps=pose_timesteps)


def _independent(make_policy, mix: dict[str, float] | None = None, **overrides) -> PadPolicy:
    kwargs = {"noise_levels": "independent"} | ({"noise_level_mix": mix} if mix else {}) | overrides
    return randomize(make_policy(**kwargs))


def _clean_targets(policy, batch):
    current, present, _ = policy.inputs.conditioning(batch)
    return policy.inputs.targets(batch, present)


def test_independent_levels_reach_each_modality_and_its_loss(make_policy):
    policy = _independent(make_policy, {"independent": 1.0})
    policy.diffusion.model = recorder = _Recorder(policy.diffusion.model)
    batch = train_batch(policy.config, batch_size=64)
    batch["action"] = torch.ones_like(batch["action"])  # clean poses of 1: the noisy pose's mean is sqrt(abar_t)
    torch.manual_seed(0)
    loss, info = policy.forward(batch)
    call = recorder.calls[0]
    t_image, t_pose = call["t"], call["pose_t"]
    assert (t_image != t_pose).float().mean() > 0.9  # each modality draws its own level
    abar = policy.diffusion.noise_scheduler.alphas_cumprod
    pose_mean = call["x"][POSE].noisy.mean(1)
    # The pose was noised at its own level, not at the image's.
    own = (pose_mean - abar[t_pose].sqrt()).abs().mean()
    other = (pose_mean - abar[t_image].sqrt()).abs().mean()
    assert own < 0.5 * other
    assert info["pose_loss"] > 0 and info["image_loss"] > 0


@pytest.mark.parametrize(
    ("case", "clean", "no_loss"),
    [("forward_dynamics", POSE, POSE), ("inverse_dynamics", IMAGE, IMAGE), ("video", None, POSE)],
)
def test_each_training_case_feeds_and_scores_what_it_says(make_policy, case, clean, no_loss):
    policy = _independent(make_policy, {case: 1.0})
    policy.diffusion.model = recorder = _Recorder(policy.diffusion.model)
    batch = train_batch(policy.config, batch_size=8)
    targets = _clean_targets(policy, batch)
    current, present, text = policy.inputs.conditioning(batch)
    terms = policy.diffusion.compute_loss(targets, current, present, text)
    call = recorder.calls[0]
    other = IMAGE if no_loss == POSE else POSE
    assert terms.present[no_loss].sum() == 0 and terms.per_sample[no_loss].abs().sum() == 0
    assert terms.present[other].sum() == 8 and (terms.per_sample[other] > 0).all()
    if clean is not None:  # given exactly, at timestep 0
        torch.testing.assert_close(call["x"][clean].noisy, targets[clean])
        assert ((call["pose_t"] if clean == POSE else call["t"]) == 0).all()
    else:  # video: the pose is pure noise at the last timestep
        assert (call["pose_t"] == policy.config.num_train_timesteps - 1).all()


def test_video_only_samples_never_train_on_clean_frames(make_policy):
    policy = _independent(make_policy, {"inverse_dynamics": 1.0})
    batch = train_batch(policy.config, batch_size=4)
    batch["pose_is_pad"] = torch.tensor([True, True, False, False])
    current, present, text = policy.inputs.conditioning(batch)
    terms = policy.diffusion.compute_loss(_clean_targets(policy, batch), current, present, text)
    assert terms.present[IMAGE].tolist() == [1.0, 1.0, 0.0, 0.0]  # no poses to infer: frames stay noised
    assert terms.present[POSE].tolist() == [0.0, 0.0, 1.0, 1.0]


@pytest.mark.parametrize("noise_levels", ["independent", "shared"])
@pytest.mark.parametrize("mode", PREDICT_MODES)
def test_each_mode_keeps_the_given_modality_and_denoises_the_other(make_policy, noise_levels, mode):
    policy = randomize(make_policy(noise_levels=noise_levels))
    batch = train_batch(policy.config, batch_size=3)
    targets = _clean_targets(policy, batch)
    torch.manual_seed(0)
    prediction = policy.predict(batch, mode=mode)
    images, poses = prediction.image_latents.flatten(1, 2), prediction.poses.flatten(1)
    assert torch.equal(poses, targets[POSE]) == (mode == "forward_dynamics")
    assert torch.equal(images, targets[IMAGE]) == (mode == "inverse_dynamics")
    assert torch.isfinite(images).all() and torch.isfinite(poses).all()


def test_the_given_modality_steers_the_denoised_one(make_policy):
    policy = _independent(make_policy)
    batch = train_batch(policy.config, batch_size=2)
    other = dict(batch) | {"action": -batch["action"]}
    frames = dict(batch)
    frames["observation.image"] = batch["observation.image"].clone()
    frames["observation.image"][:, 1:] = 1 - frames["observation.image"][:, 1:]
    results = {}
    for name, b, mode in [("fd", batch, "forward_dynamics"), ("fd_other", other, "forward_dynamics"),
                          ("id", batch, "inverse_dynamics"), ("id_other", frames, "inverse_dynamics")]:
        torch.manual_seed(0)
        results[name] = policy.predict(b, mode=mode)
    assert not torch.allclose(results["fd"].image_latents, results["fd_other"].image_latents)
    assert not torch.allclose(results["id"].poses, results["id_other"].poses)


def test_conditioning_modes_say_what_they_need(make_policy):
    policy = _independent(make_policy)
    with pytest.raises(KeyError, match="action"):
        policy.predict(observation(policy.config), mode="forward_dynamics")
    with pytest.raises(ValueError, match="k\\+1"):
        policy.predict(observation(policy.config), mode="inverse_dynamics")
    with pytest.raises(ValueError, match="prediction mode"):
        policy.predict(train_batch(policy.config), mode="dream")


def test_a_shared_noise_checkpoint_runs_in_every_mode_and_starts_an_independent_one(make_policy, tmp_path):
    shared = randomize(make_policy())
    shared.save_pretrained(tmp_path / "shared")
    loaded = PadPolicy.from_pretrained(tmp_path / "shared")
    batch = train_batch(loaded.config, batch_size=2)
    for mode in PREDICT_MODES:
        prediction = loaded.predict(batch, mode=mode)
        assert torch.isfinite(prediction.image_latents).all() and torch.isfinite(prediction.poses).all()
    # Fine-tuned with independent levels, the new pose-timestep embedding starts at zero: the model is the
    # shared one (with the same attention) until it learns.
    shared = randomize(make_policy(image_attends_to_other_modalities=True))
    independent = make_policy(noise_levels="independent")
    missing = independent.load_state_dict(shared.state_dict(), strict=False).missing_keys
    assert missing and all(k.startswith("diffusion.model.pose_t_embed.") for k in missing)
    current, present, text = shared.inputs.conditioning(batch)
    from lerobot_pad.model.dit import Modality

    x = {n: Modality(torch.randn_like(v), current[n], present[n]) for n, v in _clean_targets(shared, batch).items()}
    t = torch.tensor([10, 900])
    # per-modality conditioning: the same as the shared model when both levels are the shared one
    ours, theirs = independent.model(x, t, text, pose_timesteps=t), shared.model(x, t, text)
    for name in (IMAGE, POSE):
        torch.testing.assert_close(ours[name], theirs[name])
    # summed conditioning (checkpoints before 0.5): the pose's level adds nothing until it is learned
    summed = make_policy(noise_levels="independent", timestep_conditioning="summed")
    summed.load_state_dict(shared.state_dict(), strict=False)
    ours = summed.model(x, t, text, pose_timesteps=torch.tensor([500, 3]))
    for name in (IMAGE, POSE):
        torch.testing.assert_close(ours[name], theirs[name])


def test_each_token_group_is_modulated_by_its_own_noise_level(make_policy):
    """A block whose tokens see only themselves (so no information flows between them): the image tokens'
    outputs follow the image's level only, the pose token's its own."""
    policy = randomize(make_policy(noise_levels="independent"))
    model, s = policy.model, policy.spec
    text, t = torch.randn(2, s.text_dim), torch.tensor([100, 700])
    h = torch.randn(2, s.num_tokens, s.hidden_size)
    alone = torch.eye(s.num_tokens, dtype=torch.bool)[None, None].expand(2, 1, -1, -1)

    def block_out(t_image, t_pose):
        c, c_pose, segments = model.conditioning(t_image, t_pose, text)
        return model.blocks[0](h, torch.stack([c, c_pose], dim=1), alone, segments)

    n_img = s.image_tokens
    a, b = block_out(t, torch.tensor([100, 700])), block_out(t, torch.tensor([900, 5]))
    torch.testing.assert_close(a[:, :n_img], b[:, :n_img])  # the pose's level leaves the image tokens alone
    assert not torch.allclose(a[:, n_img], b[:, n_img])  # and moves the pose token
    c = block_out(torch.tensor([900, 5]), torch.tensor([100, 700]))
    torch.testing.assert_close(a[:, n_img], c[:, n_img])  # the image's level leaves the pose token alone
    assert not torch.allclose(a[:, :n_img], c[:, :n_img])


def test_an_independent_checkpoint_written_before_per_modality_conditioning_keeps_its_conditioning(make_policy, tmp_path):
    import json

    old = randomize(make_policy(noise_levels="independent", timestep_conditioning="summed"))
    old.save_pretrained(tmp_path / "old")
    config_file = tmp_path / "old" / "config.json"
    written = json.loads(config_file.read_text())
    del written["timestep_conditioning"]  # as lerobot-pad 0.4 wrote it
    config_file.write_text(json.dumps(written))
    loaded = PadPolicy.from_pretrained(tmp_path / "old")
    assert loaded.config.timestep_conditioning == "summed" and loaded.model.spec.timestep_conditioning == "summed"
    batch = train_batch(loaded.config, batch_size=2)
    torch.manual_seed(0)
    ours = loaded.predict(batch)
    torch.manual_seed(0)
    theirs = old.eval().predict(batch)
    torch.testing.assert_close(ours.poses, theirs.poses)


@pytest.mark.parametrize(
    ("solver", "kind"),
    [("ddim", DDIMScheduler), ("dpmsolver++", DPMSolverMultistepScheduler), ("unipc", UniPCMultistepScheduler)],
)
def test_the_configured_solver_samples_and_any_checkpoint_takes_any_solver(make_policy, tmp_path, solver, kind):
    trained = randomize(make_policy())  # saved with DDIM
    trained.save_pretrained(tmp_path / "ckpt")
    # As `lerobot-eval --policy.path=<ckpt> --policy.solver=... --policy.num_inference_steps=4` loads it.
    config = PreTrainedConfig.from_pretrained(tmp_path / "ckpt", cli_overrides=[f"--solver={solver}", "--num_inference_steps=4"])
    policy = PadPolicy.from_pretrained(tmp_path / "ckpt", config=config)
    assert isinstance(policy.diffusion.samplers[IMAGE], kind) and policy.config.solver == solver
    policy.diffusion.model = recorder = _Recorder(policy.diffusion.model)
    action = policy.select_action(observation(policy.config))
    assert action.shape == (2, policy.config.action_dim) and torch.isfinite(action).all()
    assert len(recorder.calls) == 4


class _KnowsTheAnswer(torch.nn.Module):
    """A clean-sample denoiser that always returns the same latents and poses."""

    def __init__(self, images, poses):
        super().__init__()
        self.images, self.poses = images, poses

    def forward(self, x, timesteps, text, pose_timesteps=None):
        return {IMAGE: self.images.expand_as(x[IMAGE].noisy), POSE: self.poses.expand_as(x[POSE].noisy)}


@pytest.mark.parametrize("solver", ["ddim", "dpmsolver++", "unipc"])
def test_every_solver_lands_on_a_perfect_denoisers_answer(make_policy, solver):
    policy = make_policy(prediction_type="sample", solver=solver, num_inference_steps=6)
    s = policy.spec
    images = torch.rand(1, s.n_future * s.latent_channels, s.latent_size, s.latent_size) - 0.5
    poses = torch.rand(1, s.pose_target_dim) - 0.5
    policy.diffusion.model = _KnowsTheAnswer(images, poses)
    torch.manual_seed(0)
    prediction = policy.predict(observation(policy.config, batch_size=1))
    # DDIM's last step (t=0 with set_alpha_to_one=False) keeps ~1% of the noise; the others end at sigma 0.
    tolerance = 0.05 if solver == "ddim" else 1e-3
    torch.testing.assert_close(prediction.poses.flatten(1), poses, atol=tolerance, rtol=0)
    torch.testing.assert_close(prediction.image_latents.flatten(1, 2), images, atol=tolerance, rtol=0)


def test_bad_noise_settings_are_refused(make_policy):
    with pytest.raises(ValueError, match="noise_levels"):
        make_policy(noise_levels="per_token")
    with pytest.raises(ValueError, match="noise_level_mix"):
        make_policy(noise_levels="independent", noise_level_mix={"forward": 1.0})
    with pytest.raises(ValueError, match="solver"):
        make_policy(solver="euler")


class _KnowsTheVelocity(torch.nn.Module):
    """A v-prediction denoiser that knows the clean answer: v = (sqrt(a) x_t - x0) / sqrt(1 - a)."""

    def __init__(self, answers, alphas_cumprod):
        super().__init__()
        self.answers, self.alphas_cumprod = answers, alphas_cumprod

    def forward(self, x, timesteps, text, pose_timesteps=None):
        a = self.alphas_cumprod[timesteps]
        out = {}
        for name, answer in self.answers.items():
            noisy = x[name].noisy
            a_n = a.view(-1, *([1] * (noisy.ndim - 1)))
            out[name] = (a_n.sqrt() * noisy - answer.expand_as(noisy)) / (1 - a_n).sqrt()
        return out


@pytest.mark.parametrize("solver", ["ddim", "dpmsolver++", "unipc"])
def test_v_prediction_samples_the_answer_of_a_perfect_denoiser(make_policy, solver):
    policy = make_policy(prediction_type="v_prediction", solver=solver, num_inference_steps=6, clip_sample=False)
    s = policy.spec
    answers = {
        IMAGE: torch.rand(1, s.n_future * s.latent_channels, s.latent_size, s.latent_size) - 0.5,
        POSE: torch.rand(1, s.pose_target_dim) - 0.5,
    }
    policy.diffusion.model = _KnowsTheVelocity(answers, policy.diffusion.noise_scheduler.alphas_cumprod)
    torch.manual_seed(0)
    prediction = policy.predict(observation(policy.config, batch_size=1))
    tolerance = 0.05 if solver == "ddim" else 1e-3
    torch.testing.assert_close(prediction.poses.flatten(1), answers[POSE], atol=tolerance, rtol=0)


def test_v_prediction_target_and_min_snr_weights(make_policy):
    policy = make_policy(prediction_type="v_prediction", snr_gamma=5.0)
    diffusion = policy.diffusion
    t = torch.tensor([10, 300, 900])
    clean, noise = torch.randn(3, 6), torch.randn(3, 6)
    a = diffusion.noise_scheduler.alphas_cumprod[t][:, None]
    torch.testing.assert_close(diffusion._target(clean, noise, t), a.sqrt() * noise - (1 - a).sqrt() * clean)
    snr = (a / (1 - a))[:, 0]
    torch.testing.assert_close(diffusion._loss_weight(t), snr.clamp(max=5.0) / (snr + 1))
    assert diffusion._loss_weight(t)[0] < 0.9 and diffusion._loss_weight(t)[2] == pytest.approx(snr[2] / (snr[2] + 1))
    eps = make_policy(snr_gamma=5.0).diffusion
    torch.testing.assert_close(eps._loss_weight(t), snr.clamp(max=5.0) / snr)  # epsilon: min(SNR, 5) / SNR
    assert make_policy().diffusion._loss_weight(t) == 1.0
    # The weights reach the loss: a batch at one low-noise level loses exactly that factor.
    batch = train_batch(policy.config)
    policy.diffusion.draw_noise_levels = lambda present: _at(present, 10)
    torch.manual_seed(0)
    weighted = policy.forward(batch)[1]["image_loss"]
    unweighted_policy = make_policy(prediction_type="v_prediction")
    unweighted_policy.load_state_dict(policy.state_dict())
    unweighted_policy.diffusion.draw_noise_levels = lambda present: _at(present, 10)
    torch.manual_seed(0)
    unweighted = unweighted_policy.forward(batch)[1]["image_loss"]
    assert weighted == pytest.approx(unweighted * diffusion._loss_weight(torch.tensor([10]))[0].item(), rel=1e-4)
    with pytest.raises(ValueError, match="snr_gamma"):
        make_policy(snr_gamma=0.0)


def _at(present, step: int):
    from lerobot_pad.diffusion import NoiseLevels

    b = present[IMAGE].shape[0]
    t = torch.full((b,), step, dtype=torch.long)
    none = {n: torch.zeros(b, dtype=torch.bool) for n in present}
    return NoiseLevels(t, t, none, none)


def test_only_an_old_independent_checkpoint_keeps_the_summed_conditioning(make_policy, tmp_path):
    import json

    from lerobot_pad.checkpoints import keep_legacy_settings

    for written_levels, expected in (("shared", "per_modality"), ("independent", "summed")):
        policy = make_policy(noise_levels="independent")  # fine-tuning with independent levels
        folder = tmp_path / written_levels
        folder.mkdir()
        written = {"type": "pad", "noise_levels": written_levels, "position_layout": "dit"}
        (folder / "config.json").write_text(json.dumps(written))
        keep_legacy_settings(policy, str(folder / "model.safetensors"))
        assert policy.config.timestep_conditioning == expected and policy.model.spec.timestep_conditioning == expected
        assert policy.diffusion.spec is policy.model.spec
