"""What PAD imagines on a dataset episode: for frames of the episode, the current frame, the k imagined
future frames (as the policy, or given the episode's own actions: forward dynamics) and the true ones
below, as PNG grids and one MP4."""

from __future__ import annotations

import logging
from pathlib import Path

import torch
from torch import Tensor
from tqdm import tqdm

from lerobot_pad.loading import load_policy, open_dataset
from lerobot_pad.model.image_encoders import side_by_side
from lerobot_pad.viz.drawing import imagination_grid, save_mp4, save_png

logger = logging.getLogger(__name__)
IMAGINE_MODES = ("policy", "forward_dynamics", "video")  # the prediction modes whose frames are imagined


@torch.no_grad()
def imagine_episode(
    checkpoint: str | Path,
    dataset_root: str | Path,
    repo_id: str | None,
    episode: int,
    output_dir: str | Path,
    every: int | None = None,
    num_inference_steps: int | None = None,
    seed: int = 0,
    device: str = "cpu",
    mode: str = "policy",
) -> list[Path]:
    """Writes, for frames of one dataset episode, the current frame / imagined / true futures as PNGs
    and all of them as one MP4. Returns the written paths (PNGs then the MP4).

    Args:
        checkpoint: A PAD pretrained_model folder.
        repo_id: The dataset's repo id (None: the checkpoint's training dataset, see `open_dataset`).
        every: Frames between two pictures (default k * frame_interval).
        mode: What the imagined row answers (`PadPolicy.predict`): "policy" (the frames the policy expects
            while choosing its own actions), "forward_dynamics" (the frames it expects from the dataset's
            own actions / future states: what the model thinks those actions do, beside what they did) or
            "video" (the frames alone).
    """
    if mode not in IMAGINE_MODES:
        raise ValueError(f"Unknown mode {mode!r}: choose one of {list(IMAGINE_MODES)}.")
    policy, preprocessor, _ = load_policy(checkpoint, device)
    c = policy.config
    if c.type != "pad":
        raise ValueError(f"{checkpoint} holds a {c.type!r} policy, not a PAD one: it imagines no frames.")
    dataset = open_dataset(c, dataset_root, repo_id, episodes=[episode])
    every = every or c.frame_interval * c.n_future_frames
    output_dir = Path(output_dir)
    grids, written = [], []
    torch.manual_seed(seed)
    for index in tqdm(range(0, len(dataset), every), desc=f"imagining episode {episode}", unit="frame"):
        item = dataset[index]
        # (k+1, 3, S, P*S): the predicted cameras side by side, as the model imagines them
        frames = side_by_side([item[key] for key in c.predicted_camera_keys], policy.encoders.image.size)
        # a batch of one sample with its delta frames (LeRobot's batch step adds no dimension to those)
        batch = {k: v[None] for k, v in item.items() if isinstance(v, Tensor)}
        batch["task"] = [item["task"]]
        batch = preprocessor(batch)
        prediction = policy.predict(batch, num_inference_steps=num_inference_steps, mode=mode)
        imagined = policy.decode_frames(prediction)[0]
        pad = item.get(f"{c.camera_key}_is_pad")  # LeRobot's: the frames past the episode's end
        grid = imagination_grid(frames[0], imagined, frames[1:], None if pad is None else ~pad[1:])
        grids.append(grid)
        written.append(save_png(grid, output_dir / f"episode_{episode:04d}_frame_{index:05d}.png"))
    written.append(save_mp4(grids, output_dir / f"episode_{episode:04d}.mp4", fps=2))
    logger.info("wrote %d pictures and %s", len(grids), written[-1])
    return written
