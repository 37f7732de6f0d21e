"""The random shift of a training sample's frames (config.random_shift): one offset moves all k+1 frames
of a sample (and its extra frames) alike, training shifts, execution and random_shift=0 do not."""

from __future__ import annotations

import itertools

import pytest
import torch
from conftest import train_batch

from lerobot_pad import PadConfig
from lerobot_pad.model.augment import draw_shifts, shift_frames
from lerobot_pad.model.dit import EXTRA, IMAGE


def test_a_shift_moves_the_scene_and_replicates_the_border():
    frames = torch.arange(2 * 2 * 1 * 4 * 4, dtype=torch.float32).view(2, 2, 1, 4, 4)
    out = shift_frames(frames, torch.tensor([[1, 0], [0, -2]]), 2)
    # Sample 0 one row down: row 0 repeats the old first row, the last row falls off.
    torch.testing.assert_close(out[0, :, :, 1:], frames[0, :, :, :3])
    torch.testing.assert_close(out[0, :, :, 0], frames[0, :, :, 0])
    # Sample 1 two columns left: the last column fills the two it uncovers; both frames move alike.
    torch.testing.assert_close(out[1, ..., :2], frames[1, ..., 2:])
    torch.testing.assert_close(out[1, ..., 2:], frames[1, ..., 3:].expand(2, 1, 4, 2))
    assert torch.equal(shift_frames(frames, torch.zeros(2, 2, dtype=torch.long), 2), frames)


def test_drawn_shifts_cover_the_range_and_no_more():
    torch.manual_seed(0)
    shifts = draw_shifts(2000, 2, torch.device("cpu"))
    assert shifts.shape == (2000, 2) and set(shifts.unique().tolist()) == {-2, -1, 0, 1, 2}


def _denoiser_inputs(policy, batch: dict) -> tuple[dict, dict]:
    """(clean targets, clean current values) that forward() hands the diffusion loss."""
    seen = {}

    def capture(clean, current, present, text):
        seen.update(clean=clean, current=current)
        return real(clean, current, present, text)

    real = policy.diffusion.compute_loss
    policy.diffusion.compute_loss = capture
    try:
        policy.forward(batch)
    finally:
        policy.diffusion.compute_loss = real
    return seen["clean"], seen["current"]


def _frames(policy, clean: dict, current: dict, name: str, channels: int) -> torch.Tensor:
    """(B, k+1, C, h, w): the current latent, then the k future ones."""
    future = clean[name].view(clean[name].shape[0], -1, channels, *clean[name].shape[-2:])
    return torch.cat([current[name][:, None], future], dim=1)


def test_training_shifts_all_frames_of_a_sample_alike_and_execution_does_not(make_policy):
    plain = make_policy(extra=True)
    shifted = make_policy(extra=True, random_shift=2)
    shifted.load_state_dict(plain.state_dict())
    batch = train_batch(plain.config, batch_size=8)
    clean, current = _denoiser_inputs(plain.train(), batch)
    image = _frames(plain, clean, current, IMAGE, plain.spec.latent_channels)  # (8, 3, 3, 16, 16)
    extra = _frames(plain, clean, current, EXTRA, plain.spec.extra_channels)

    torch.manual_seed(0)
    clean_s, current_s = _denoiser_inputs(shifted.train(), batch)
    image_s = _frames(shifted, clean_s, current_s, IMAGE, shifted.spec.latent_channels)
    extra_s = _frames(shifted, clean_s, current_s, EXTRA, shifted.spec.extra_channels)
    offsets = []
    for b in range(8):  # the one offset that explains sample b's current image explains all its frames
        found = [
            s for s in itertools.product(range(-2, 3), repeat=2)
            if torch.equal(shift_frames(image[b : b + 1, :1], torch.tensor([s]), 2), image_s[b : b + 1, :1])
        ]
        assert found, f"sample {b}: the current frame is not a shift of at most 2 pixels of the true one"
        s = torch.tensor([found[0]])
        torch.testing.assert_close(image_s[b : b + 1], shift_frames(image[b : b + 1], s, 2))
        torch.testing.assert_close(extra_s[b : b + 1], shift_frames(extra[b : b + 1], s, 2))  # same size: same offset
        offsets.append(found[0])
    assert any(s != (0, 0) for s in offsets)
    torch.testing.assert_close(clean_s["pose"], clean["pose"])  # the poses are not images

    clean_e, current_e = _denoiser_inputs(shifted.eval(), batch)  # evaluation: no augmentation
    torch.testing.assert_close(_frames(shifted, clean_e, current_e, IMAGE, shifted.spec.latent_channels), image)


def test_a_bad_shift_is_refused_with_the_fix(make_policy):
    with pytest.raises(ValueError, match=r"random_shift must be >= 0.*e\.g\. 2"):
        PadConfig(random_shift=-1)
    with pytest.raises(ValueError, match=r"random_shift=8 latent pixels moves the 16x16 latents.*at most 7"):
        make_policy(random_shift=8)
