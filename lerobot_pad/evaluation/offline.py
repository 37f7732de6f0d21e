"""Offline prediction quality of a checkpoint on LeRobotDataset frames (e.g. held-out demos): each of its
predictions against the baseline that needs no model. A ratio below 1 means the policy beats the baseline.

  - PAD, poses as action targets: mean absolute error of the first predicted action and of the whole
    chunk (robot units) vs always predicting the dataset's mean action, and vs the image-blind "same
    frame" baseline: the mean of the dataset's other episodes' chunks from the same frame index (a
    policy that ignores the image and only knows how far into the episode it is; on demos that start
    from the same pose it is hard to beat early in the episode);
  - PAD, poses as state targets: distance in cm between the first predicted future hand position and the
    true one vs the "stay where you are" baseline (the true displacement), the cosine between predicted
    and true displacement (what the pose controller executes), and the gripper-opening error;
  - PAD, images: mean squared error, pixels in [0, 1] at the model's resolution, of each of the k
    predicted future frames vs the true frame and vs copying the current frame (a model that learned
    nothing about motion can at best match the copy baseline);
  - a LeRobot diffusion-policy checkpoint: its action figures only (first action and its executed chunk
    of n_action_steps), on the same frames, so the two policies' action errors compare directly.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import torch
from torch.utils.data import DataLoader
from tqdm import tqdm

from lerobot_pad.loading import load_policy, open_dataset, read_config
from lerobot_pad.model.image_encoders import side_by_side

if TYPE_CHECKING:
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.processor import PolicyProcessorPipeline

Figures = dict[str, float | int | list[float]]


class UnsupportedCheckpointError(ValueError):
    """A checkpoint of a policy type these figures are not defined for (only 'pad' and 'diffusion')."""


def evenly_spaced(length: int, count: int) -> list[int]:
    """min(length, count) distinct indices into range(length), spread evenly from 0."""
    n = min(length, count)
    return [i * length // n for i in range(n)]


def _frames(
    config: PreTrainedConfig, root: Path, repo_id: str | None, episodes: list[int] | None, max_frames: int, batch_size: int
) -> tuple[dict, DataLoader]:
    """(the dataset's stats, a loader of up to max_frames frames spread evenly over the dataset), with the
    policy's delta timestamps: the same frames for every policy (they depend only on the dataset and
    max_frames)."""
    dataset = open_dataset(config, root, repo_id, episodes)
    subset = torch.utils.data.Subset(dataset, evenly_spaced(len(dataset), max_frames))
    return dataset.meta.stats, DataLoader(subset, batch_size=batch_size, shuffle=False, num_workers=0)


def _require(config: PreTrainedConfig, policy_type: str, checkpoint: Path) -> None:
    if config.type != policy_type:
        raise UnsupportedCheckpointError(f"{checkpoint} is a {config.type!r} checkpoint, not a {policy_type!r} one.")


class SameFrameChunks:
    """The image-blind baseline: for a sample at frame f of episode e, the mean over the dataset's other
    episodes of their actions at frames f, f+1, ... (clamped at each episode's end, as LeRobot pads)."""

    def __init__(self, root: Path, repo_id: str, length: int):
        from lerobot.datasets.lerobot_dataset import LeRobotDataset

        data = LeRobotDataset(repo_id, root=root).hf_dataset
        actions = torch.stack(list(data["action"])).float()  # (N, A)
        episodes = torch.as_tensor(data["episode_index"])
        self.rows = {int(e): i for i, e in enumerate(episodes.unique().tolist())}
        chunks = [actions[episodes == e] for e in self.rows]
        longest = max(len(c) for c in chunks) + length
        # (E, longest, A): each episode padded with its last action
        self.padded = torch.stack([torch.cat([c, c[-1:].expand(longest - len(c), -1)]) for c in chunks])
        self.length = length

    def __call__(self, episode: torch.Tensor, frame: torch.Tensor) -> torch.Tensor | None:
        """(B, length, A) for the samples' episode and frame indices (B,); None with a single episode."""
        if len(self.rows) < 2:
            return None
        out = []
        for e, f in zip(episode.tolist(), frame.tolist(), strict=True):
            window = self.padded[:, f : f + self.length]  # (E, length, A)
            own = self.rows.get(int(e))
            others = window if own is None else torch.cat([window[:own], window[own + 1 :]])
            out.append(others.mean(0))
        return torch.stack(out)


def _action_errors(
    chunk: torch.Tensor, truth: torch.Tensor, mean_action: torch.Tensor, same_frame: torch.Tensor | None = None
) -> dict[str, torch.Tensor]:
    """Per-sample MAE of the first action and of the whole chunk, of the policy, of the mean action and
    (if given) of the same-frame baseline, and the first action's error per action dimension ("_per_dim",
    (B, A)). chunk, truth, same_frame: (B, n, A) in robot units."""
    first = (chunk[:, 0] - truth[:, 0]).abs()  # (B, A)
    out = {
        "action_first_mae": first.mean(-1),
        "action_first_mae_per_dim": first,
        "action_chunk_mae": (chunk - truth).abs().mean((1, 2)),
        "mean_action_first_mae": (mean_action - truth[:, 0]).abs().mean(-1),
        "mean_action_chunk_mae": (mean_action - truth).abs().mean((1, 2)),
    }
    if same_frame is not None:
        blind_first = (same_frame[:, 0] - truth[:, 0]).abs()  # (B, A)
        out["same_frame_first_mae"] = blind_first.mean(-1)
        out["same_frame_first_mae_per_dim"] = blind_first
        out["same_frame_chunk_mae"] = (same_frame - truth).abs().mean((1, 2))
    return out


def _means(sums: dict[str, torch.Tensor | float], n: int) -> dict[str, float | list[float]]:
    """Per-sample figures summed over the batches -> their means over the n samples (a list per dimension
    for the per-dimension figures)."""
    out: dict[str, float | list[float]] = {}
    for name, total in sums.items():
        mean = total / n
        out[name] = mean.tolist() if torch.is_tensor(mean) and mean.ndim else float(mean)
    return out


def _add_action_ratios(out: dict) -> None:
    out["action_first_ratio"] = out["action_first_mae"] / out["mean_action_first_mae"]
    out["action_chunk_ratio"] = out["action_chunk_mae"] / out["mean_action_chunk_mae"]
    if "same_frame_first_mae" in out:
        out["action_first_ratio_same_frame"] = out["action_first_mae"] / out["same_frame_first_mae"]
        out["action_chunk_ratio_same_frame"] = out["action_chunk_mae"] / out["same_frame_chunk_mae"]


def _unnormalize_chunk(post: PolicyProcessorPipeline, normalized: torch.Tensor) -> torch.Tensor:
    """(B, n, A) normalised actions -> robot units, one step at a time through the postprocessor."""
    return torch.stack([post(normalized[:, i]) for i in range(normalized.shape[1])], 1).cpu()


@torch.no_grad()
def prediction_quality(
    checkpoint: Path,
    root: Path,
    repo_id: str | None = None,
    episodes: list[int] | None = None,
    num_inference_steps: int | None = None,
    max_frames: int = 64,
    batch_size: int = 16,
    seed: int = 0,
    device: str | None = None,
    modes: bool = False,
    solver: str | None = None,
) -> Figures:
    """PAD's pose and image figures and their model-free baselines (see the module docstring), averaged
    over up to max_frames frames of the dataset at `root` (only `episodes`, if given).

    Args:
        repo_id: The dataset's repo id (None: the checkpoint's training dataset).
        num_inference_steps: Solver steps per prediction (default: the checkpoint's).
        device: Where the policy runs (None: the checkpoint's device).
        solver: The sampler (`PadConfig.solver`; default: the checkpoint's).
        modes: Also the pose figures of the inverse-dynamics mode (poses given the true future frames,
            prefixed "inverse_dynamics_") and the image figures of the forward-dynamics mode (frames given
            the true actions / future states, prefixed "forward_dynamics_"): 3x the predictions.
    """
    policy, pre, post = load_policy(checkpoint, device, {} if solver is None else {"solver": solver})
    c = policy.config
    _require(c, "pad", checkpoint)
    stats, loader = _frames(c, root, repo_id, episodes, max_frames, batch_size)
    torch.manual_seed(seed)
    mean_action = torch.as_tensor(stats["action"]["mean"]).float()
    action_targets = c.pose_target == "action"
    same_frame = SameFrameChunks(root, loader.dataset.dataset.repo_id, c.action_horizon) if action_targets else None
    sums: dict[str, torch.Tensor | float] = {}

    def add(name: str, value: torch.Tensor) -> None:  # value: per-sample figures, summed over the batch
        sums[name] = sums.get(name, 0.0) + value.sum(0)

    def pose_figures(prediction, raw, prefix: str) -> None:
        state = raw["observation.state"]  # (B, k+1, S), robot units
        if c.pose_target == "action":
            truth = raw["action"]  # (B, horizon, A)
            blind = same_frame(raw["episode_index"], raw["frame_index"])
            chunk = _unnormalize_chunk(post, prediction.poses)
            for name, value in _action_errors(chunk, truth, mean_action, blind).items():
                add(prefix + name, value)
            return
        future = policy.unnormalize_state(prediction.poses.cpu())  # (B, k, S), robot units
        true_step = state[:, 1, :3] - state[:, 0, :3]
        pred_step = future[:, 0, :3] - state[:, 0, :3]
        add(prefix + "state_first_cm", 100 * (future[:, 0, :3] - state[:, 1, :3]).norm(dim=-1))
        add(prefix + "stay_first_cm", 100 * true_step.norm(dim=-1))
        add(prefix + "state_all_cm", 100 * (future[..., :3] - state[:, 1:, :3]).norm(dim=-1).mean(-1))
        add(prefix + "stay_all_cm", 100 * (state[:, 1:, :3] - state[:, :1, :3]).norm(dim=-1).mean(-1))
        add(prefix + "displacement_cosine", torch.nn.functional.cosine_similarity(pred_step, true_step, dim=-1))
        if state.shape[-1] > 3:
            add(prefix + "gripper_first_abs", (future[:, 0, 3] - state[:, 1, 3]).abs())

    def image_figures(prediction, raw, prefix: str) -> None:
        predicted = policy.decode_frames(prediction).cpu()  # (B, k, 3, s, P*s)
        # (B, k+1, 3, s, P*s): the predicted cameras' frames in [0, 1], side by side as predicted
        true = side_by_side([raw[key] for key in c.predicted_camera_keys], predicted.shape[-2]).clamp(0, 1)
        add(prefix + "image_mse", ((predicted - true[:, 1:]) ** 2).mean((2, 3, 4)))
        if not prefix:
            add("copy_current_mse", ((true[:, :1] - true[:, 1:]) ** 2).mean((2, 3, 4)))
        cameras = c.predicted_camera_keys
        if len(cameras) > 1:  # each camera's own figures too ("image_mse/<camera>")
            for key, mine, its in zip(cameras, predicted.chunk(len(cameras), -1), true.chunk(len(cameras), -1), strict=True):
                add(f"{prefix}image_mse/{key}", ((mine - its[:, 1:]) ** 2).mean((2, 3, 4)))
                if not prefix:
                    add(f"copy_current_mse/{key}", ((its[:, :1] - its[:, 1:]) ** 2).mean((2, 3, 4)))

    n = 0
    for raw in tqdm(loader, desc="batches", unit="batch"):
        batch = pre({k: v for k, v in raw.items() if isinstance(v, torch.Tensor)} | {"task": list(raw["task"])})
        prediction = policy.predict(batch, num_inference_steps)
        n += raw[c.camera_key].shape[0]
        pose_figures(prediction, raw, "")
        image_figures(prediction, raw, "")
        if modes:  # the same question asked with the other modality given: what each mode knows
            pose_figures(policy.predict(batch, num_inference_steps, mode="inverse_dynamics"), raw, "inverse_dynamics_")
            image_figures(policy.predict(batch, num_inference_steps, mode="forward_dynamics"), raw, "forward_dynamics_")

    out: Figures = {"frames": n} | _means(sums, n)
    if c.pose_target == "action":
        _add_action_ratios(out)
    else:
        out["state_first_ratio"] = out["state_first_cm"] / out["stay_first_cm"]
    for prefix in ("", "forward_dynamics_") if modes else ("",):
        out[prefix + "image_ratio"] = [p / q for p, q in zip(out[prefix + "image_mse"], out["copy_current_mse"], strict=True)]
        for key in c.predicted_camera_keys if len(c.predicted_camera_keys) > 1 else ():
            out[f"{prefix}image_ratio/{key}"] = [
                p / q for p, q in zip(out[f"{prefix}image_mse/{key}"], out[f"copy_current_mse/{key}"], strict=True)
            ]
    if modes and c.pose_target == "action":
        for part in ("first", "chunk"):
            out[f"inverse_dynamics_action_{part}_ratio"] = (
                out[f"inverse_dynamics_action_{part}_mae"] / out[f"mean_action_{part}_mae"]
            )
    return out


@torch.no_grad()
def diffusion_action_quality(
    checkpoint: Path,
    root: Path,
    repo_id: str | None = None,
    episodes: list[int] | None = None,
    num_inference_steps: int | None = None,
    max_frames: int = 64,
    batch_size: int = 16,
    seed: int = 0,
    device: str | None = None,
) -> dict[str, float | int]:
    """The action figures of prediction_quality for a LeRobot diffusion-policy checkpoint, on the same
    frames (num_inference_steps, if given, replaces the checkpoint's before the policy is built)."""
    overrides = {} if num_inference_steps is None else {"num_inference_steps": num_inference_steps}
    policy, pre, post = load_policy(checkpoint, device, overrides)
    config = policy.config
    _require(config, "diffusion", checkpoint)
    stats, loader = _frames(config, root, repo_id, episodes, max_frames, batch_size)
    torch.manual_seed(seed)
    mean_action = torch.as_tensor(stats["action"]["mean"]).float()
    now = config.n_obs_steps - 1  # the action chunk starts n_obs_steps - 1 steps in the past
    same_frame = SameFrameChunks(root, loader.dataset.dataset.repo_id, config.n_action_steps)
    sums: dict[str, torch.Tensor | float] = {}
    n = 0
    for raw in tqdm(loader, desc="batches", unit="batch"):
        truth = raw["action"][:, now : now + config.n_action_steps]  # (B, n_action_steps, A)
        obs = pre({k: v for k, v in raw.items() if isinstance(v, torch.Tensor) and k != "action"})
        if config.image_features:  # (B, n_obs_steps, n_cameras, 3, H, W), as DiffusionPolicy.select_action
            obs["observation.images"] = torch.stack([obs[key] for key in config.image_features], dim=-4)
        normalized = policy.diffusion.generate_actions(obs)  # (B, n_action_steps, A)
        blind = same_frame(raw["episode_index"], raw["frame_index"])
        for name, value in _action_errors(_unnormalize_chunk(post, normalized), truth, mean_action, blind).items():
            sums[name] = sums.get(name, 0.0) + value.sum(0)
        n += truth.shape[0]
    out: dict[str, float | int | list[float]] = {"frames": n} | _means(sums, n)
    _add_action_ratios(out)
    return out


def _numbers(values: list[float]) -> str:
    return "[" + ", ".join(f"{v:.3f}" for v in values) + "]"


def report(result: dict) -> str:
    """The figures of prediction_quality or diffusion_action_quality as a few lines of text."""
    lines = [f"over {result['frames']} frames (ratio < 1: the policy beats the baseline)"]
    if "action_first_mae" in result:
        lines.append(
            f"first action MAE {result['action_first_mae']:.4f} vs mean action {result['mean_action_first_mae']:.4f}"
            f" (ratio {result['action_first_ratio']:.2f}); whole chunk {result['action_chunk_mae']:.4f} vs "
            f"{result['mean_action_chunk_mae']:.4f} (ratio {result['action_chunk_ratio']:.2f})"
        )
        if "same_frame_first_mae" in result:
            lines.append(
                f"vs the other episodes' actions at the same frame (image-blind): first {result['same_frame_first_mae']:.4f} "
                f"(ratio {result['action_first_ratio_same_frame']:.2f}), chunk {result['same_frame_chunk_mae']:.4f} "
                f"(ratio {result['action_chunk_ratio_same_frame']:.2f})"
            )
        per_dim = "first action MAE per action dimension: policy " + _numbers(result["action_first_mae_per_dim"])
        if "same_frame_first_mae_per_dim" in result:
            per_dim += ", same frame " + _numbers(result["same_frame_first_mae_per_dim"])
        lines.append(per_dim)
    else:
        lines.append(
            f"first future hand position off by {result['state_first_cm']:.2f} cm vs {result['stay_first_cm']:.2f} cm "
            f"for staying put (ratio {result['state_first_ratio']:.2f}); all k: {result['state_all_cm']:.2f} vs "
            f"{result['stay_all_cm']:.2f} cm; displacement cosine {result['displacement_cosine']:.2f}"
            + (f"; gripper opening error {result['gripper_first_abs']:.3f}" if "gripper_first_abs" in result else "")
        )
    if "image_mse" not in result:
        return "\n".join(lines)
    lines.append(
        "future frames MSE "
        + ", ".join(f"{p:.4f}" for p in result["image_mse"])
        + " vs copying the current frame "
        + ", ".join(f"{q:.4f}" for q in result["copy_current_mse"])
        + " (ratios " + ", ".join(f"{r:.2f}" for r in result["image_ratio"]) + ")"
    )
    for key in sorted(k.split("/", 1)[1] for k in result if k.startswith("image_ratio/")):
        lines.append(f"  {key}: ratios " + ", ".join(f"{r:.2f}" for r in result[f"image_ratio/{key}"]))
    if "forward_dynamics_image_mse" in result:
        lines.append(
            "forward dynamics (frames given the true poses) MSE "
            + ", ".join(f"{p:.4f}" for p in result["forward_dynamics_image_mse"])
            + " (ratios " + ", ".join(f"{r:.2f}" for r in result["forward_dynamics_image_ratio"]) + ")"
        )
    if "inverse_dynamics_action_first_mae" in result:
        lines.append(
            f"inverse dynamics (actions given the true frames): first action MAE "
            f"{result['inverse_dynamics_action_first_mae']:.4f} (ratio {result['inverse_dynamics_action_first_ratio']:.2f}),"
            f" whole chunk {result['inverse_dynamics_action_chunk_mae']:.4f} "
            f"(ratio {result['inverse_dynamics_action_chunk_ratio']:.2f})"
        )
    elif "inverse_dynamics_state_first_cm" in result:
        lines.append(
            f"inverse dynamics (poses given the true frames): first future hand position off by "
            f"{result['inverse_dynamics_state_first_cm']:.2f} cm, all k {result['inverse_dynamics_state_all_cm']:.2f} cm"
        )
    return "\n".join(lines)


QUALITY: dict[str, Callable[..., dict]] = {"pad": prediction_quality, "diffusion": diffusion_action_quality}


def checkpoint_quality(
    checkpoint: Path,
    root: Path,
    repo_id: str | None = None,
    episodes: list[int] | None = None,
    num_inference_steps: int | None = None,
    max_frames: int = 64,
    batch_size: int = 16,
    seed: int = 0,
    modes: bool = False,
    solver: str | None = None,
) -> Figures:
    """prediction_quality of a PAD checkpoint (with `modes`, also its inverse- and forward-dynamics figures),
    diffusion_action_quality of a diffusion-policy one.

    Raises:
        UnsupportedCheckpointError: Any other policy type.
    """
    policy_type = read_config(checkpoint).type
    if policy_type not in QUALITY:
        raise UnsupportedCheckpointError(
            f"{checkpoint} is a {policy_type!r} checkpoint: these figures measure 'pad' and 'diffusion' checkpoints."
        )
    extra = {"modes": modes, "solver": solver} if policy_type == "pad" else {}
    return QUALITY[policy_type](
        checkpoint, root, repo_id, episodes, num_inference_steps, max_frames, batch_size, seed, **extra
    )
