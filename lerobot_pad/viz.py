"""Pictures of what PAD imagines: the current frame beside the k predicted future frames (and the true
ones where known), as PNG grids and MP4 videos.

Dataset mode, for the frames of a dataset episode (true future frames in the second row):

    lerobot-pad-imagine --checkpoint outputs/train/pad/checkpoints/last/pretrained_model \\
        --dataset_root data/pad_toy --episode 0 --output_dir outputs/imagined

Rollout mode, while the policy acts in LeRobot's Meta-World env (lerobot-eval's own rollout; one MP4 per
episode with the env frame beside the imagined ones, a PNG grid per replan; see lerobot_pad.rollout_viz):

    lerobot-pad-imagine --checkpoint <pretrained_model> --env.task=reach-v3 [--n_episodes 1] [--max_steps N]
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

import numpy as np
import torch
from torch import Tensor
from tqdm import tqdm

SEPARATOR = 4  # pixels between tiles


def to_uint8(images: Tensor, size: int) -> np.ndarray:
    """(N, 3, H, W) in [0, 1] -> (N, size, size, 3) uint8, resized to a common tile size."""
    from lerobot_pad.model.image_encoders import resize

    images = resize(images.float().cpu(), size).clamp(0, 1)
    return (images.permute(0, 2, 3, 1).numpy() * 255).round().astype(np.uint8)


def imagination_grid(
    current: Tensor, predicted: Tensor, truth: Tensor | None = None, truth_valid: Tensor | None = None, tile: int = 128
) -> np.ndarray:
    """One sample as a picture. current (3, H, W); predicted (k, 3, h, w); truth (k, 3, H, W) or None;
    truth_valid (k,) bool: which true frames exist (False past the end of an episode).

    Row 1: the current frame, then the k imagined future frames. Row 2 (with truth): blank, then the
    true future frames (grey where the episode had ended). Always the same size for the same k.
    Returns (rows*tile + gaps, (k+1)*tile + gaps, 3) uint8 on a white background.
    """
    k = predicted.shape[0]
    rows = [[to_uint8(current[None], tile)[0], *to_uint8(predicted, tile)]]
    if truth is not None:
        true_tiles = to_uint8(truth, tile)
        if truth_valid is not None:
            true_tiles[~truth_valid.cpu().numpy().astype(bool)] = 200
        rows.append([np.full((tile, tile, 3), 255, np.uint8), *true_tiles])
    step = tile + SEPARATOR
    grid = np.full((len(rows) * step - SEPARATOR, (k + 1) * step - SEPARATOR, 3), 255, np.uint8)
    for r, row in enumerate(rows):
        for c, image in enumerate(row):
            grid[r * step : r * step + tile, c * step : c * step + tile] = image
    return grid


def save_png(image: np.ndarray, path: str | Path) -> Path:
    from PIL import Image

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    Image.fromarray(image).save(tmp, format="PNG")
    tmp.replace(path)  # never a half-written picture
    return path


def save_mp4(frames: list[np.ndarray], path: str | Path, fps: int = 4) -> Path:
    import imageio.v2 as imageio

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.stem + ".tmp.mp4")
    # even sizes for yuv420p
    h, w = (frames[0].shape[0] // 2) * 2, (frames[0].shape[1] // 2) * 2
    with imageio.get_writer(tmp, fps=fps, codec="libx264", macro_block_size=1, quality=8) as writer:
        for frame in frames:
            writer.append_data(frame[:h, :w])
    tmp.replace(path)
    return path


@torch.no_grad()
def imagine_episode(
    checkpoint: str | Path,
    dataset_root: str | Path,
    repo_id: str,
    episode: int,
    output_dir: str | Path,
    every: int | None = None,
    num_inference_steps: int | None = None,
    seed: int = 0,
    device: str = "cpu",
) -> list[Path]:
    """Writes, for frames of one dataset episode, the current frame / imagined / true futures as PNGs
    and all of them as one MP4. Returns the written paths (PNGs then the MP4)."""
    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata
    from lerobot.policies.factory import make_pre_post_processors
    from lerobot_pad import PadPolicy

    policy = PadPolicy.from_pretrained(checkpoint)
    policy.config.device = device
    policy.to(device).eval()
    c = policy.config
    meta = LeRobotDatasetMetadata(repo_id, root=dataset_root)
    if episode >= meta.total_episodes:
        raise ValueError(f"episode {episode} does not exist: the dataset has {meta.total_episodes} episodes.")
    dataset = LeRobotDataset(
        repo_id, root=dataset_root, episodes=[episode], delta_timestamps=resolve_delta_timestamps(c, meta)
    )
    preprocessor, _ = make_pre_post_processors(
        c, pretrained_path=str(checkpoint), preprocessor_overrides={"device_processor": {"device": device}}
    )
    every = every or c.frame_interval * c.n_future_frames
    output_dir = Path(output_dir)
    grids, written = [], []
    torch.manual_seed(seed)
    for index in tqdm(range(0, len(dataset), every), desc=f"imagining episode {episode}", unit="frame"):
        item = dataset[index]
        frames = item[c.camera_key]  # (k+1, 3, H, W)
        batch = {k: v for k, v in item.items() if isinstance(v, Tensor)}
        batch["task"] = [item["task"]]
        batch = preprocessor(batch)
        prediction = policy.predict(batch, num_inference_steps=num_inference_steps)
        imagined = policy.decode_frames(prediction)[0]
        pad = item.get(f"{c.camera_key}_is_pad")
        grid = imagination_grid(frames[0], imagined, frames[1:], None if pad is None else ~pad[1:])
        grids.append(grid)
        written.append(save_png(grid, output_dir / f"episode_{episode:04d}_frame_{index:05d}.png"))
    written.append(save_mp4(grids, output_dir / f"episode_{episode:04d}.mp4", fps=2))
    logging.info("wrote %d pictures and %s", len(grids), written[-1])
    return written


DATASET_ONLY = ("repo_id", "episode", "every")
ROLLOUT_ONLY = ("env_type", "n_episodes", "max_steps", "tile", "fps")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", required=True, help="a PAD pretrained_model folder")
    mode = parser.add_argument_group("what to imagine on (exactly one)")
    mode.add_argument("--dataset_root", default=None, help="dataset mode: a LeRobotDataset folder")
    mode.add_argument("--env.task", dest="env_task", default=None,
                      help="rollout mode: Meta-World task(s) as lerobot-eval takes them, e.g. reach-v3")
    dataset = parser.add_argument_group("dataset mode")
    dataset.add_argument("--repo_id", default=None, help="dataset repo id (default: read from the checkpoint's train config)")
    dataset.add_argument("--episode", type=int, default=None, help="dataset episode (default 0)")
    dataset.add_argument("--every", type=int, default=None, help="frames between two pictures (default k * interval)")
    rollout = parser.add_argument_group("rollout mode")
    rollout.add_argument("--env.type", dest="env_type", default=None, choices=["metaworld"],
                         help="LeRobot's env (Meta-World, the default and only one)")
    rollout.add_argument("--n_episodes", type=int, default=None, help="episodes per task (default 1)")
    rollout.add_argument("--max_steps", type=int, default=None, help="cut episodes after N steps (default: the env's 500)")
    rollout.add_argument("--tile", type=int, default=None, help="side of each picture in pixels (default 128)")
    rollout.add_argument("--fps", type=int, default=None, help="video frame rate (default 20; lerobot-eval uses 80)")
    parser.add_argument("--num_inference_steps", type=int, default=None)
    parser.add_argument("--output_dir", default="outputs/imagined")
    parser.add_argument("--seed", type=int, default=None,
                        help="default 0 (dataset mode), 1000 as lerobot-eval (rollout mode: episode i gets seed + i)")
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args(argv)
    if (args.dataset_root is None) == (args.env_task is None):
        parser.error(
            "give exactly one of --dataset_root <dir> (pictures for a dataset episode) or --env.task=<task> "
            "(a rollout in LeRobot's Meta-World env)"
            + (", not both." if args.dataset_root is not None else ".")
        )
    wrong = ROLLOUT_ONLY if args.dataset_root is not None else DATASET_ONLY
    given = [f"--{name.replace('env_', 'env.')}" for name in wrong if getattr(args, name) is not None]
    if given:
        this = "--dataset_root" if args.dataset_root is not None else "--env.task"
        parser.error(f"{', '.join(given)} cannot be used with {this}.")

    if args.env_task is not None:
        from lerobot_pad.metaworld.rendering import RenderingUnavailableError
        from lerobot_pad.metaworld.tasks import UnknownTaskError
        from lerobot_pad.rollout_viz import (
            DEFAULT_FPS, DEFAULT_SEED, DEFAULT_TILE, RolloutSettingsError, imagine_rollout,
        )

        try:
            results = imagine_rollout(
                args.checkpoint, args.env_task, n_episodes=1 if args.n_episodes is None else args.n_episodes,
                output_dir=args.output_dir, seed=DEFAULT_SEED if args.seed is None else args.seed,
                max_steps=args.max_steps, num_inference_steps=args.num_inference_steps, device=args.device,
                tile=DEFAULT_TILE if args.tile is None else args.tile, fps=DEFAULT_FPS if args.fps is None else args.fps,
            )
        except (RolloutSettingsError, UnknownTaskError, RenderingUnavailableError) as e:
            parser.exit(2, f"{parser.prog}: error: {e}\n")
        successes = sum(r.success for r in results)
        print(f"imagined rollouts: {successes}/{len(results)} successful; videos and PNG grids in {args.output_dir}")
        return

    repo_id = args.repo_id or _train_repo_id(Path(args.checkpoint)) or "local/dataset"
    paths = imagine_episode(
        args.checkpoint, args.dataset_root, repo_id, 0 if args.episode is None else args.episode, args.output_dir,
        args.every, args.num_inference_steps, 0 if args.seed is None else args.seed, args.device,
    )
    print(f"imagined futures: {len(paths) - 1} PNG grids and {paths[-1]}")


def _train_repo_id(checkpoint: Path) -> str | None:
    import json

    train_config = checkpoint / "train_config.json"
    if train_config.is_file():
        return json.loads(train_config.read_text()).get("dataset", {}).get("repo_id")
    return None


if __name__ == "__main__":
    main()
