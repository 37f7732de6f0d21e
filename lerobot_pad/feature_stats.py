"""The normalisation statistics a PAD checkpoint keeps, and LeRobot's normaliser steps over them.

LeRobot's processors normalise batches with the dataset's statistics; the policy keeps a copy of the
state and action statistics as buffers in model.safetensors, so that a checkpoint alone can map its
predicted poses to robot units (the pose controller) and robot-unit actions back (`normalizer_step`).
"""

from __future__ import annotations

import torch
from lerobot.configs.types import NormalizationMode
from torch import Tensor, nn

STAT_NAMES = ("min", "max", "mean", "std", "q01", "q99", "q10", "q90")  # what LeRobot's modes may use


class FeatureStats(nn.Module):
    """The normalisation statistics of one feature, as buffers saved with the weights (NaN: unknown)."""

    def __init__(self, dim: int, stats: dict | None = None):
        super().__init__()
        for name in STAT_NAMES:
            self.register_buffer(name, torch.full((dim,), float("nan")))
        self.set(stats)

    def set(self, stats: dict | None) -> None:
        for name in STAT_NAMES:
            value = (stats or {}).get(name)
            if value is not None:
                getattr(self, name).copy_(torch.as_tensor(value, dtype=torch.float32).reshape(-1))

    def as_dict(self) -> dict[str, Tensor]:
        return {n: getattr(self, n) for n in STAT_NAMES if not torch.isnan(getattr(self, n)).any()}


def normalizer_step(step_class, config, key: str, stats: FeatureStats):
    """LeRobot's (Un)NormalizerProcessorStep for one feature of `config` over the kept statistics."""
    feature = config.input_features[key] if key in config.input_features else config.output_features[key]
    mode = NormalizationMode(config.normalization_mapping[feature.type.value])
    if mode is not NormalizationMode.IDENTITY and not stats.as_dict():
        raise ValueError(
            f"This policy has no normalisation statistics for {key} (it was built without dataset_stats): "
            "train it with lerobot-train on a dataset, or pass dataset_stats=dataset.meta.stats."
        )
    return step_class(features={key: feature}, norm_map=config.normalization_mapping, stats={key: stats.as_dict()})
