"""Random-shift augmentation of a training sample's frames (DrQ's random shift, Kostrikov et al. 2020).

Every frame of one sample (the current one and the k future ones, and the extra modality's) moves by
the same whole-pixel offset: the border is replicated, the frame cropped back to its size. What the
denoiser learns stays consistent within the sample (the gripper moves towards the button in the
shifted image as in the true one), while the absolute position of the scene in the frame varies from
sample to sample, so a policy trained on a few demos cannot pin its actions to single pixels. The
diffusion policy of Chi et al. does the same with its random crop.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor


def draw_shifts(batch_size: int, max_shift: int, device: torch.device) -> Tensor:
    """(B, 2) integer offsets (dy, dx), each uniform in [-max_shift, max_shift], from torch's global RNG
    (which LeRobot's train loop seeds)."""
    return torch.randint(-max_shift, max_shift + 1, (batch_size, 2), device=device)


def shift_frames(frames: Tensor, shifts: Tensor, max_shift: int) -> Tensor:
    """frames (B, T, C, h, w) moved by shifts (B, 2) = (dy, dx) pixels, each within [-max_shift, max_shift],
    the same for the T frames of a sample: out[b, t, c, i, j] = frames[b, t, c, clamp(i - dy), clamp(j - dx)]
    (a positive dx moves the scene right; the edge pixel fills what it uncovers). max_shift sets the
    padding, so that the shifts never have to be read back from the device."""
    b, t, c, h, w = frames.shape
    p = int(max_shift)
    if p == 0:
        return frames
    padded = F.pad(frames.reshape(b, t * c, h, w), (p, p, p, p), mode="replicate")  # (B, TC, h+2p, w+2p)
    start = p - shifts.to(torch.long)  # (B, 2): the first padded row/column of the crop
    rows = start[:, 0, None] + torch.arange(h, device=frames.device)  # (B, h)
    cols = start[:, 1, None] + torch.arange(w, device=frames.device)  # (B, w)
    out = padded.gather(2, rows[:, None, :, None].expand(b, t * c, h, w + 2 * p))  # (B, TC, h, w+2p)
    out = out.gather(3, cols[:, None, None, :].expand(b, t * c, h, w))  # (B, TC, h, w)
    return out.view(b, t, c, h, w)
