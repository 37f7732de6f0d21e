"""A saved policy and the dataset it is measured on: a checkpoint folder -> (policy, preprocessor,
postprocessor), and a LeRobotDataset opened with that policy's delta timestamps (for PAD the k+1 true
frames of every sample, also when its latent cache makes lerobot-train load only the current one).

Works for any LeRobot policy type the installed LeRobot knows (PAD registers itself when lerobot_pad is
imported; LeRobot's diffusion policy is built in), through LeRobot's own `get_policy_class` and
`make_pre_post_processors`, so the policy and its saved processors are the ones lerobot-eval would load.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata
    from lerobot.policies.pretrained import PreTrainedPolicy
    from lerobot.processor import PolicyProcessorPipeline

DEFAULT_REPO_ID = "local/dataset"  # a label only: with a local root, LeRobotDataset reads the files there


def make_processors(
    config: PreTrainedConfig,
    checkpoint: str | Path,
    device: str | None = None,
    rename_map: dict[str, str] | None = None,
) -> tuple[PolicyProcessorPipeline, PolicyProcessorPipeline]:
    """The checkpoint's saved (preprocessor, postprocessor), with the device and the observation renames
    overridden as lerobot-eval overrides them (None: as saved)."""
    from lerobot.policies.factory import make_pre_post_processors

    overrides: dict[str, dict] = {}
    if device is not None:
        overrides["device_processor"] = {"device": device}
    if rename_map is not None:
        overrides["rename_observations_processor"] = {"rename_map": rename_map}
    return make_pre_post_processors(config, pretrained_path=str(checkpoint), preprocessor_overrides=overrides)


def read_config(checkpoint: str | Path) -> PreTrainedConfig:
    """The policy config of a checkpoint, of any type LeRobot knows or PAD."""
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.policies import factory  # noqa: F401  (registers LeRobot's own policy configs)

    import lerobot_pad.configuration_pad  # noqa: F401  (registers "pad")

    return PreTrainedConfig.from_pretrained(checkpoint)


def load_policy(
    checkpoint: str | Path, device: str | None = None, config_overrides: Mapping[str, Any] | None = None
) -> tuple[PreTrainedPolicy, PolicyProcessorPipeline, PolicyProcessorPipeline]:
    """(policy in eval mode, preprocessor, postprocessor) of a pretrained_model folder.

    Args:
        checkpoint: A pretrained_model folder (config.json, model.safetensors, the processors' files).
        device: Where the policy and the preprocessor's output go (None: the checkpoint's device).
        config_overrides: Config fields set before the policy is built, as `--policy.<field>=` does
            (e.g. num_inference_steps of a diffusion policy, which reads it when built).

    The returned policy's `config.pretrained_path` is the checkpoint (see `open_dataset`).
    """
    from lerobot.policies.factory import get_policy_class

    config = read_config(checkpoint)
    for name, value in (config_overrides or {}).items():
        setattr(config, name, value)
    if device is not None:
        config.device = device
    policy = get_policy_class(config.type).from_pretrained(checkpoint, config=config).eval()
    policy.config.pretrained_path = Path(checkpoint)
    preprocessor, postprocessor = make_processors(policy.config, checkpoint, device=device)
    return policy, preprocessor, postprocessor


def train_repo_id(checkpoint: str | Path | None) -> str | None:
    """The dataset repo id the checkpoint was trained on (its train_config.json), or None."""
    train_config = Path(checkpoint) / "train_config.json" if checkpoint is not None else None
    if train_config is None or not train_config.is_file():
        return None
    return json.loads(train_config.read_text()).get("dataset", {}).get("repo_id")


def frame_delta_timestamps(policy_config: PreTrainedConfig, meta: LeRobotDatasetMetadata) -> dict[str, list] | None:
    """LeRobot's delta timestamps of the policy (resolve_delta_timestamps), with every observation key at
    the frames a sample is made of when the policy says (PAD's `frame_delta_indices`: now and the k future
    frames, whether its latent cache is on or not; lerobot-train asks only `observation_delta_indices`),
    and the action chunk at `action_chunk_indices` (lerobot-train asks `action_delta_indices`)."""
    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.utils.constants import ACTION, OBS_PREFIX

    deltas = resolve_delta_timestamps(policy_config, meta) or {}
    frames = getattr(policy_config, "frame_delta_indices", None)
    if frames is not None:
        deltas |= {key: [i / meta.fps for i in frames] for key in meta.features if key.startswith(OBS_PREFIX)}
    chunk = getattr(policy_config, "action_chunk_indices", None)
    if chunk is not None:
        deltas[ACTION] = [i / meta.fps for i in chunk]
    return deltas or None


def open_dataset(
    policy_config: PreTrainedConfig,
    root: str | Path,
    repo_id: str | None = None,
    episodes: Sequence[int] | None = None,
) -> LeRobotDataset:
    """The LeRobotDataset at `root` (only `episodes`, if given) with the delta timestamps of the policy, so
    every item holds the frames the policy is trained on (e.g. PAD's now, t+i, ..., t+k*i).

    repo_id defaults to the one in the train_config.json of `policy_config.pretrained_path` (the
    checkpoint `load_policy` read), else "local/dataset".

    Raises:
        ValueError: An episode the dataset does not have.
    """
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata

    repo_id = repo_id or train_repo_id(getattr(policy_config, "pretrained_path", None)) or DEFAULT_REPO_ID
    meta = LeRobotDatasetMetadata(repo_id, root=root)
    for episode in episodes or ():
        if not 0 <= episode < meta.total_episodes:
            raise ValueError(f"episode {episode} does not exist: the dataset has {meta.total_episodes} episodes.")
    return LeRobotDataset(
        repo_id,
        root=root,
        episodes=None if episodes is None else list(episodes),
        delta_timestamps=frame_delta_timestamps(policy_config, meta),
    )
