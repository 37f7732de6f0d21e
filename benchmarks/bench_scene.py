#!/usr/bin/env python
"""What an env step of LeRobot's Meta-World env costs in each scene (lerobot_pad.metaworld.scene), side by
side in one run: the env lerobot-eval builds (`lerobot.envs.factory.make_env`), stepped with zero actions,
each step rendering its 480x480 observation; CPU seconds of this process (Mesa's EGL renders on the CPU,
in this process's threads) and wall seconds, per step, and each scene's cost over the default scene's and
over the fast scene's (the recoloured and moved-camera scenes are the fast one in another place).

Usage (from the repo root):
    MUJOCO_GL=egl .venv/bin/python benchmarks/bench_scene.py [--task button-press-v3] [--steps 100]
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

from lerobot_pad.metaworld.scene import SCENES, metaworld_scene  # noqa: E402


def step_costs(task: str, steps: int, scene: str) -> tuple[float, float]:
    """(CPU seconds, wall seconds) per env step, its observation render included, in `scene`."""
    from lerobot.envs.factory import make_env

    from lerobot_pad.compat import MetaworldEnvConfig

    with metaworld_scene(scene):
        envs = make_env(MetaworldEnvConfig(task=task), n_envs=1)
        env = next(iter(next(iter(envs.values())).values()))
        env.reset(seed=0)
    action = np.zeros((1, 4), dtype=np.float32)
    env.step(action)  # warm-up
    cpu, wall = time.process_time(), time.perf_counter()
    for _ in range(steps):
        env.step(action)
    cpu, wall = time.process_time() - cpu, time.perf_counter() - wall
    env.close()
    return cpu / steps, wall / steps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", default="button-press-v3")
    parser.add_argument("--steps", type=int, default=100)
    args = parser.parse_args()
    costs = {scene: step_costs(args.task, args.steps, scene) for scene in SCENES}
    base_cpu, base_wall = costs["default"]
    fast_cpu = costs["fast"][0]
    print(f"{args.task}, {args.steps} env steps per scene")
    print(f"{'scene':<18} {'CPU ms/step':>12} {'wall ms/step':>13} {'CPU / default':>14} {'wall / default':>15} "
          f"{'CPU / fast':>11}")
    for scene, (cpu, wall) in costs.items():
        print(f"{scene:<18} {1000 * cpu:>12.1f} {1000 * wall:>13.1f} {cpu / base_cpu:>14.2f} {wall / base_wall:>15.2f} "
              f"{cpu / fast_cpu:>11.2f}")


if __name__ == "__main__":
    main()
