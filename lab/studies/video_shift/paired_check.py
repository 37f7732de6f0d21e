#!/usr/bin/env python
"""Whether a demo is the same episode in every scene: the collector's first demo of each task (collector
seed 0, slot 0) recorded in each scene to its end, its actions, states and environment states compared
with the source scene's (exactly), and its frames' mean absolute difference from the source's (0-255).

Usage (from the repo root):
    MUJOCO_GL=egl .venv/bin/python lab/studies/video_shift/paired_check.py \
        [--tasks button-press-v3,handle-press-v3,plate-slide-v3,window-open-v3] [--scenes fast_recolored,...]
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

from lerobot_pad.datasets.metaworld.recording import ExpertRecorder, RecordingSettings, episode_seed  # noqa: E402

HELDOUT = "button-press-v3,handle-press-v3,plate-slide-v3,window-open-v3"


def record(task: str, scene: str, size: int):
    """The collector's first demo of `task` (seed 0) in `scene`, at `size` px."""
    recorder = ExpertRecorder(RecordingSettings(image_size=size, scene=scene, keep_failures=True))
    try:
        return recorder.record_episode(task, episode_seed(0, task, slot=0, attempt=0))
    finally:
        recorder.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tasks", default=HELDOUT)
    parser.add_argument("--source", default="fast")
    parser.add_argument("--scenes", default="fast_recolored,fast_moved_camera")
    parser.add_argument("--image_size", type=int, default=32)
    args = parser.parse_args()
    print(f"{'task':<18} {'scene':<18} {'steps':>5} {'same episode':>12} {'frames |diff|':>13}")
    for task in args.tasks.split(","):
        source = record(task, args.source, args.image_size)
        for scene in args.scenes.split(","):
            target = record(task, scene, args.image_size)
            same = (len(target.actions) == len(source.actions)
                    and all(np.array_equal(getattr(target, f), getattr(source, f))
                            for f in ("actions", "states", "environment_states", "successes")))
            difference = np.abs(target.images.astype(float) - source.images.astype(float)).mean() if same else float("nan")
            print(f"{task:<18} {scene:<18} {len(target.actions):>5} {str(same):>12} {difference:>13.1f}")


if __name__ == "__main__":
    main()
