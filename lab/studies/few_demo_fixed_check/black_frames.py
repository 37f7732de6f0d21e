"""The episodes of LeRobot datasets (images stored as PNG frames) that hold a black frame: for each camera,
how many of an episode's frames have a mean pixel value below --threshold (a Meta-World view never
does; depth frames are left out).

    python lab/studies/few_demo_fixed_check/black_frames.py /work/exp/audit/tuning /work/exp/audit/data3
"""

from __future__ import annotations

import argparse
import io
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
from PIL import Image

from lerobot_pad.features import DEPTH


def black_frames(root: Path, threshold: float) -> tuple[int, list[tuple[int, str, int, int]]]:
    """(episodes, [(episode, camera, frames, black frames)]) of the dataset at `root`."""
    episodes, found = 0, []
    for file in sorted((root / "data").rglob("*.parquet")):
        table = pq.read_table(file).to_pandas()
        cameras = [c for c in table.columns if c.startswith("observation.image") and c != DEPTH]  # depth may be dark
        for episode, rows in table.groupby("episode_index"):
            episodes += 1
            for camera in cameras:
                means = [np.asarray(Image.open(io.BytesIO(cell["bytes"]))).mean() for cell in rows[camera]]
                if (black := sum(m < threshold for m in means)) > 0:
                    found.append((int(episode), camera, len(means), black))
    return episodes, found


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("roots", type=Path, nargs="+", help="dataset roots")
    parser.add_argument("--threshold", type=float, default=5.0)
    args = parser.parse_args()
    for root in args.roots:
        episodes, found = black_frames(root, args.threshold)
        print(f"{root}: {episodes} episodes, {len({e for e, *_ in found})} with black frames"
              + "".join(f"\n  episode {e} {c}: {b} of {n} frames black" for e, c, n, b in found))


if __name__ == "__main__":
    main()
