"""The exponential moving average (EMA) of the denoiser's weights: what PAD samples with once trained.

DiT (on which the PAD authors' code builds) and Chi et al.'s diffusion policy both act with an EMA of
the weights, not with the last optimiser step's: at a constant learning rate the last step's weights
wander around a minimum, their average sits nearer to it. torch's `AveragedModel` keeps the copy (a
submodule, so it is saved in model.safetensors, moved by `.to()` and resumed with the run); this module
adds the decay warm-up of diffusers' `EMAModel`, so that a short CPU run's average is not dominated by
its first, untrained weights.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn
from torch.optim.swa_utils import AveragedModel


def ema_decay_at(decay: float, updates: int) -> float:
    """The decay of the average's update number `updates` (1 = the first after the initial copy):
    min(decay, (1 + n) / (10 + n)); 0.5 at n = 8, 0.99 at n = 890, `decay` = 0.999 from n = 8990 on."""
    return min(decay, (1.0 + updates) / (10.0 + updates))


class DenoiserEma(AveragedModel):
    """An EMA copy of `model` (buffers follow the model, not averaged: they are its fixed position tables).

    `update_parameters(model)` after every optimiser step: the first call copies the weights, the next ones
    move the average towards them by 1 - `ema_decay_at(decay, n)`.
    """

    def __init__(self, model: nn.Module, decay: float):
        if not 0.0 < decay < 1.0:
            raise ValueError(f"ema_decay must be in (0, 1), or 0 to act with the last weights; got {decay}.")
        super().__init__(model, multi_avg_fn=self._move_average, use_buffers=False)
        self.decay = decay
        self.requires_grad_(False)  # never optimised; not seen by DDP

    def _move_average(self, averaged: list[Tensor], current: list[Tensor], n_averaged: Tensor) -> None:
        torch._foreach_lerp_(averaged, current, 1.0 - ema_decay_at(self.decay, int(n_averaged)))

    @property
    def started(self) -> bool:
        """Whether the average holds trained weights (one update at least); until then, act with the model."""
        return bool(self.n_averaged > 0)

    def restart(self) -> None:
        """The next update copies the model's weights again (fine-tuning on another dataset)."""
        self.n_averaged.zero_()
