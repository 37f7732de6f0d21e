#!/usr/bin/env python
"""One picture per Meta-World scene (lerobot_pad.metaworld.scene) of the same task and initial state: the
env's 480x480 camera frame as lerobot-pad-eval --scene=<name> renders it (shown at 240 px) beside the 32 px
frame PAD's CPU config reads (nearest-neighbour enlarged), and the mean absolute difference of that 32 px
frame from the source scene's (0-255 scale).

Usage (from the repo root):
    MUJOCO_GL=egl .venv/bin/python lab/studies/video_shift/domain_pictures.py \
        [--task button-press-v3] [--seed 0] [--source fast] [--output_dir docs/images]
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
from PIL import Image  # noqa: E402

from lerobot_pad.datasets.metaworld.recording import resize_image  # noqa: E402
from lerobot_pad.metaworld.scene import SCENES, metaworld_scene  # noqa: E402

SHOWN, POLICY = 240, 32


def first_frame(task: str, seed: int, scene: str) -> np.ndarray:
    """The first camera frame (480x480 RGB) of LeRobot's Meta-World env in `scene`, its initial state drawn
    as lerobot-pad-eval --paired_episodes draws it (NumPy's global stream seeded with `seed`)."""
    from lerobot_pad.compat import MetaworldEnv, MetaworldEnvConfig
    from lerobot_pad.metaworld.rendering import close_rendering_env

    with metaworld_scene(scene):
        env = MetaworldEnv(task=task, **MetaworldEnvConfig(task=task).gym_kwargs)
        np.random.seed(seed)
        observation, _ = env.reset(seed=seed)
    close_rendering_env(env)
    return observation["pixels"]


def picture(frame: np.ndarray) -> Image.Image:
    """The frame at SHOWN px beside its POLICY px version enlarged to SHOWN px."""
    shown = Image.fromarray(resize_image(frame, SHOWN))
    small = Image.fromarray(resize_image(frame, POLICY)).resize((SHOWN, SHOWN), Image.Resampling.NEAREST)
    canvas = Image.new("RGB", (2 * SHOWN + 8, SHOWN), (255, 255, 255))
    canvas.paste(shown, (0, 0))
    canvas.paste(small, (SHOWN + 8, 0))
    return canvas


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", default="button-press-v3")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--source", default="fast", choices=SCENES)
    parser.add_argument("--output_dir", type=Path, default=Path("docs/images"))
    args = parser.parse_args()
    frames = {scene: first_frame(args.task, args.seed, scene) for scene in SCENES}
    source = resize_image(frames[args.source], POLICY).astype(np.float64)
    args.output_dir.mkdir(parents=True, exist_ok=True)
    print(f"{args.task}, seed {args.seed}; mean |difference| of the {POLICY} px frame from the {args.source} scene's")
    for scene, frame in frames.items():
        path = args.output_dir / f"domain_{scene}.png"
        picture(frame).save(path, optimize=True)
        difference = np.abs(resize_image(frame, POLICY).astype(np.float64) - source).mean()
        print(f"{scene:<18} {difference:6.1f}  {path}")


if __name__ == "__main__":
    main()
