"""Data loading of a PAD training batch: LeRobot decoding the k+1 frames of every sample (latent_cache=off)
vs decoding only the current frame, the k+1 latents then gathered from the latent cache (the default).

For each stored resolution a small synthetic LeRobotDataset (the toy dataset, PNG images) is written, and
a torch DataLoader over LeRobotDataset is timed, side by side in the same run:

    old    : LeRobotDataset with PAD's delta timestamps (k+1 frames of observation.image and state, the
             action chunk): LeRobot decodes k+1 images per sample (plus the current row's own)
    frames : the current frame only, the action chunk still loaded by LeRobot (0.4's first cache, which
             served the frames and the future states), plus the main process's check and gather
    new    : LeRobotDataset as lerobot-train opens it with the cache on (no delta keys: one row per
             sample), plus what PadPolicy.forward adds in the main process: the thumbnail check of the
             current frame, the gather of the k+1 latents and of the action chunk (TrainingLatents.sample)

The pixels encoder's cache (image_size 32) is built once per dataset before timing (not counted).

    PYTHONPATH=. OMP_NUM_THREADS=1 HF_HUB_OFFLINE=1 .venv/bin/python benchmarks/bench_data_loading.py
    ... --sizes 64,128 --batches 2 --json out.json        (quicker)
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import tempfile
import time
from pathlib import Path

import torch

from lerobot_pad.datasets.toy import TOY_REPO_ID, make_toy_dataset


def pad_config(meta, latent_cache: str):
    from lerobot.configs.types import FeatureType

    from lerobot_pad import PadConfig
    from lerobot_pad.compat import dataset_to_policy_features

    features = dataset_to_policy_features(meta.features)
    return PadConfig(  # the CPU preset's defaults: pixels at 32 px, k=3 frames 4 apart, a 12-action chunk
        device="cpu", latent_cache=latent_cache,
        input_features={k: f for k, f in features.items() if f.type is not FeatureType.ACTION},
        output_features={k: f for k, f in features.items() if f.type is FeatureType.ACTION},
    )


def seconds_per_batch(dataset, batch_size: int, workers: int, batches: int, after=None) -> float:
    """Mean seconds per batch over `batches` batches after a first one (worker start-up, warm-up);
    `after(batch)`, if given, is timed with each batch (the main process's work on it)."""
    loader = torch.utils.data.DataLoader(dataset, batch_size=batch_size, shuffle=True, num_workers=workers,
                                         drop_last=True, generator=torch.Generator().manual_seed(0))
    it = iter(loader)
    first = next(it)
    if after is not None:
        after(first)
    start = time.perf_counter()
    for _ in range(batches):
        batch = next(it)
        if after is not None:
            after(batch)
    return (time.perf_counter() - start) / batches


def measure(size: int, args, tmp: Path) -> list[dict]:
    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata

    from lerobot_pad.latents.training import TrainingLatents
    from lerobot_pad.model.image_encoders import PixelEncoder

    root = tmp / f"toy{size}"
    with contextlib.redirect_stderr(open(os.devnull, "w")):  # noqa: SIM115 - the writer's progress bars
        make_toy_dataset(root, episodes=args.episodes, length=args.length, image_size=size)
    meta = LeRobotDatasetMetadata(TOY_REPO_ID, root=root)
    off, on = pad_config(meta, "off"), pad_config(meta, str(tmp / "cache"))
    old_deltas = resolve_delta_timestamps(off, meta)
    old = LeRobotDataset(TOY_REPO_ID, root=root, delta_timestamps=old_deltas)
    frames_only = LeRobotDataset(TOY_REPO_ID, root=root, delta_timestamps={"action": old_deltas["action"]})
    new = LeRobotDataset(TOY_REPO_ID, root=root, delta_timestamps=resolve_delta_timestamps(on, meta))
    assert old[0]["observation.image"].ndim == 4 and new[0]["observation.image"].ndim == 3
    assert frames_only[0]["action"].ndim == 2 and new[0]["action"].ndim == 1
    cache = TrainingLatents(on, meta, PixelEncoder(3, on.image_size))
    t0 = time.perf_counter()
    with contextlib.redirect_stderr(open(os.devnull, "w")):  # noqa: SIM115
        cache.sample(new[0] | {k: new[0][k][None] for k in ("index", "episode_index", "observation.image")})
    build_s = time.perf_counter() - t0
    rows = []
    for workers in args.workers:
        old_s = seconds_per_batch(old, args.batch_size, workers, args.batches)
        new_s = seconds_per_batch(new, args.batch_size, workers, args.batches)
        gathered = []

        def gather(batch, gathered=gathered):
            t = time.perf_counter()
            cache.sample(batch)
            gathered.append(time.perf_counter() - t)

        frames_s = seconds_per_batch(frames_only, args.batch_size, workers, args.batches, after=gather)
        gathered.clear()
        total_s = seconds_per_batch(new, args.batch_size, workers, args.batches, after=gather)
        rows.append({"size": size, "workers": workers, "old_s": old_s, "frames_only_s": frames_s,
                     "new_loader_s": new_s, "gather_check_s": sum(gathered[1:]) / max(1, len(gathered) - 1),
                     "new_total_s": total_s, "ratio": old_s / total_s, "frames_only_ratio": old_s / frames_s,
                     "cache_build_s": build_s, "frames": int(meta.total_frames)})
        print(f"  {size:>4} px, {workers} workers: old {old_s:.3f} s, frames only {frames_s:.3f} s, "
              f"new {total_s:.3f} s", flush=True)
    return rows


def table(rows: list[dict], args) -> str:
    k1 = pad_config_frames()
    lines = [
        f"Seconds per batch of {args.batch_size} (mean of {args.batches} batches after a first one), toy dataset "
        f"{args.episodes}x{args.length} frames, PNG; old: LeRobot decodes the k+1={k1} frames and loads the "
        "action chunk; frames only: the current frame, LeRobot still loads the chunk; new: one row per sample, "
        "plus the cache's thumbnail check and gather of latents and chunk (in the main process).",
        "",
        "| stored px | workers | old: k+1 decoded (s) | frames only (s) | new: loader (s) | new: check + gather (s) "
        "| new total (s) | old / frames only | old / new |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(f"| {r['size']} | {r['workers']} | {r['old_s']:.3f} | {r['frames_only_s']:.3f} | "
                     f"{r['new_loader_s']:.3f} | {r['gather_check_s']:.4f} | {r['new_total_s']:.3f} | "
                     f"{r['frames_only_ratio']:.2f} | {r['ratio']:.2f} |")
    return "\n".join(lines)


def pad_config_frames() -> int:
    from lerobot_pad import PadConfig

    return len(PadConfig(device="cpu").frame_delta_indices)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sizes", default="64,128,256,480", help="stored image sides, comma-separated")
    parser.add_argument("--workers", default="0,2", help="DataLoader num_workers values, comma-separated")
    parser.add_argument("--episodes", type=int, default=4)
    parser.add_argument("--length", type=int, default=40)
    parser.add_argument("--batch_size", type=int, default=32)
    parser.add_argument("--batches", type=int, default=3)
    parser.add_argument("--json", type=Path, default=None, help="also write the rows there")
    args = parser.parse_args()
    args.workers = [int(w) for w in args.workers.split(",")]
    torch.set_num_threads(1)
    tmp = Path(tempfile.mkdtemp(prefix="bench_data_loading_"))
    rows = []
    for size in (int(s) for s in args.sizes.split(",")):
        rows += measure(size, args, tmp)
    print()
    print(table(rows, args))
    if args.json is not None:
        args.json.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
