"""lerobot_pad.diffusion: the masked per-modality loss, the noise levels of each training case and the
samplers of the four prediction modes, on a tiny joint DiT with random weights (CPU, milliseconds)."""

from __future__ import annotations

import pytest
import torch

from lerobot_pad.diffusion import NOISE_CASES, LossTerms, NoiseSchedule, PadDiffusion
from lerobot_pad.model.dit import EXTRA, IMAGE, POSE, JointDiT, JointDiTSpec

B, K, C, SIDE, POSE_DIM, STATE_DIM, TEXT_DIM, STEPS = 4, 2, 3, 8, 6, 3, 8, 3


def diffusion(k: int = K, noise_levels: str = "shared", seed: int = 0, **schedule) -> PadDiffusion:
    """A 1-block DiT over k future 8x8 latents and a 6-d pose target, weights random (DiT's zero init
    would make every output 0 and every test vacuous)."""
    spec = JointDiTSpec(depth=1, hidden_size=32, num_heads=2, mlp_ratio=1.0, n_future=k, latent_channels=C,
                        latent_size=SIDE, patch_size=4, pose_current_dim=STATE_DIM, pose_target_dim=POSE_DIM,
                        text_dim=TEXT_DIM, pose_timestep=noise_levels == "independent")
    model = JointDiT(spec)
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in model.parameters():
            p.copy_(torch.randn(p.shape, generator=g) * 0.1)
    return PadDiffusion(model, NoiseSchedule(num_train_timesteps=100, noise_levels=noise_levels, **schedule),
                        clip={IMAGE: True, POSE: True})


def batch(k: int = K, pose_present: tuple[float, ...] = (1.0,) * B, seed: int = 1):
    """(clean, current, present, text) of one batch, keyed by modality as PadInputs gives them."""
    g = torch.Generator().manual_seed(seed)
    clean = {IMAGE: torch.randn(B, k * C, SIDE, SIDE, generator=g), POSE: torch.randn(B, POSE_DIM, generator=g)}
    current = {IMAGE: torch.randn(B, C, SIDE, SIDE, generator=g), POSE: torch.randn(B, STATE_DIM, generator=g)}
    present = {IMAGE: torch.ones(B), POSE: torch.tensor(pose_present)}
    return clean, current, present, torch.randn(B, TEXT_DIM, generator=g)


def shapes(k: int = K) -> dict[str, tuple[int, ...]]:
    return {IMAGE: (k * C, SIDE, SIDE), POSE: (POSE_DIM,)}


# ---- the loss -----------------------------------------------------------------------------------------


@pytest.mark.parametrize("noise_levels", ["shared", "independent"])
def test_a_modality_a_sample_lacks_has_no_loss_and_the_mean_is_over_those_that_have_it(noise_levels):
    torch.manual_seed(0)
    mix = {"shared": 1.0}  # every sample noised, so that every present modality has a loss
    terms = diffusion(noise_levels=noise_levels, noise_mix=mix).compute_loss(*batch(pose_present=(1, 0, 1, 0)))
    pose = terms.per_sample[POSE]
    assert pose[1] == 0 and pose[3] == 0 and (pose[[0, 2]] > 0).all()
    assert terms.present[POSE].tolist() == [1, 0, 1, 0]
    assert (terms.per_sample[IMAGE] > 0).all()  # the video-only samples still learn their frames
    # a half video-only batch weighs its pose loss like a full robot batch: the mean over the two that have it
    torch.testing.assert_close(terms.means()[POSE], pose[[0, 2]].mean())


def test_combined_losses_per_sample_average_to_the_batch_loss():
    torch.manual_seed(0)
    terms = diffusion().compute_loss(*batch(pose_present=(1, 0, 0, 1)))
    weights = {IMAGE: 1.0, POSE: 0.5}
    per_sample = terms.combine(weights, reduction="none")
    assert per_sample.shape == (B,)
    torch.testing.assert_close(per_sample.mean(), terms.combine(weights))
    with pytest.raises(ValueError, match="reduction must be 'mean' or 'none'"):
        terms.combine(weights, reduction="sum")


def test_a_batch_without_any_pose_has_a_zero_pose_loss_not_a_nan():
    terms = LossTerms({POSE: torch.zeros(3)}, {POSE: torch.zeros(3)})
    assert terms.means()[POSE] == 0 and not torch.isnan(terms.combine({POSE: 1.0}))


@pytest.mark.parametrize(("case", "clean", "noised"), [("forward_dynamics", POSE, IMAGE),
                                                        ("inverse_dynamics", IMAGE, POSE)])
def test_a_modality_given_clean_in_training_has_no_loss(case, clean, noised):
    torch.manual_seed(0)
    terms = diffusion(noise_levels="independent", noise_mix={case: 1.0}).compute_loss(*batch())
    assert (terms.per_sample[clean] == 0).all() and (terms.present[clean] == 0).all()
    assert (terms.per_sample[noised] > 0).all()


def test_zero_future_frames_pose_only_has_no_image_loss_and_denoises_no_image():
    """n_future_frames=0 ("pose only"): the image modality is conditioning only."""
    torch.manual_seed(0)
    model = diffusion(k=0)
    terms = model.compute_loss(*batch(k=0))
    assert (terms.per_sample[IMAGE] == 0).all() and (terms.present[IMAGE] == 0).all()
    assert (terms.per_sample[POSE] > 0).all() and terms.means()[IMAGE] == 0
    _, current, present, text = batch(k=0)
    out = model.sample(shapes(k=0), current, present, text, STEPS)
    assert out[IMAGE].shape == (B, 0, SIDE, SIDE) and out[POSE].shape == (B, POSE_DIM)
    assert torch.isfinite(out[POSE]).all()
    assert model.samplers[IMAGE].num_inference_steps is None  # its solver was never set up: nothing denoised


# ---- the noise levels ---------------------------------------------------------------------------------


def test_shared_levels_give_both_modalities_one_timestep_per_sample():
    levels = diffusion().draw_noise_levels(batch()[2])
    assert torch.equal(levels.image, levels.pose)
    assert not any(v.any() for v in (*levels.clean.values(), *levels.pure_noise.values()))


def test_independent_levels_follow_their_case():
    model = diffusion(noise_levels="independent")
    present = batch(pose_present=(1, 0, 1, 0))[2]
    model.schedule.noise_mix.clear()
    model.schedule.noise_mix["video"] = 1.0
    video = model.draw_noise_levels(present)
    assert (video.pose == 99).all() and video.pure_noise[POSE].all() and not video.clean[IMAGE].any()
    model.schedule.noise_mix.clear()
    model.schedule.noise_mix["inverse_dynamics"] = 1.0
    inverse = model.draw_noise_levels(present)
    # a sample without poses learns nothing from clean frames: its frames stay noised
    assert inverse.clean[IMAGE].tolist() == [True, False, True, False]
    assert (inverse.image[[0, 2]] == 0).all()
    assert set(NOISE_CASES) >= set(model.schedule.noise_mix)


# ---- sampling -----------------------------------------------------------------------------------------


@pytest.mark.parametrize("noise_levels", ["shared", "independent"])
@pytest.mark.parametrize(("mode", "given_name", "denoised"), [("forward_dynamics", POSE, IMAGE),
                                                               ("inverse_dynamics", IMAGE, POSE)])
def test_sampling_returns_the_given_modality_untouched(noise_levels, mode, given_name, denoised):
    torch.manual_seed(0)
    model = diffusion(noise_levels=noise_levels)
    clean, current, present, text = batch()
    given = {given_name: clean[given_name].clone()}
    out = model.sample(shapes(), current, present, text, STEPS, mode=mode, given=given)
    assert torch.equal(out[given_name], clean[given_name])
    assert out[denoised].shape == clean[denoised].shape and torch.isfinite(out[denoised]).all()


def test_the_given_frames_condition_the_poses_denoised():
    """Inverse dynamics: the same noise, other given future frames, other poses (the pose token attends to
    the image tokens; the frames, by default, not to the pose)."""
    model = diffusion(noise_levels="independent")
    clean, current, present, text = batch()
    poses = []
    for frames in (clean[IMAGE], -clean[IMAGE]):
        torch.manual_seed(0)
        poses.append(model.sample(shapes(), current, present, text, STEPS, mode="inverse_dynamics",
                                  given={IMAGE: frames})[POSE])
    assert not torch.allclose(poses[0], poses[1])


def test_a_mode_without_its_given_modality_or_an_unknown_one_is_refused():
    model = diffusion()
    _, current, present, text = batch()
    with pytest.raises(ValueError, match=r"'inverse_dynamics' needs the clean \['image'\]"):
        model.sample(shapes(), current, present, text, STEPS, mode="inverse_dynamics", given={POSE: torch.zeros(B, 6)})
    with pytest.raises(ValueError, match="Unknown prediction mode 'dream'"):
        model.sample(shapes(), current, present, text, STEPS, mode="dream")
    with pytest.raises(ValueError, match="Unknown solver 'euler'"):
        PadDiffusion(model.model, model.schedule, clip={}, solver="euler")
    assert EXTRA not in shapes()  # a model without the extra modality is not asked for it
