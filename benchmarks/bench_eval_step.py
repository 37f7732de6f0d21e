#!/usr/bin/env python
"""What lerobot-eval pays per Meta-World env step before any policy runs, next to a PAD plan.

lerobot-eval steps LeRobot's MetaworldEnv, which renders its 480x480 observation in every step, and
renders the env once more per step for the episode video (lerobot-eval records up to 10 episodes;
`max_episodes_rendered` is not a flag). This times both on the env lerobot-eval builds
(`lerobot.envs.factory.make_env`), and, in the same run, one PAD plan at batch 1 of the CPU config's
preset (random weights: the cost does not depend on them) with its solver, spread over the actions a
plan executes (configs/pad_metaworld_cpu.json: compact, DPM-Solver++ 10, 4 actions per plan). The 500-step figures are the floor of a failing episode and the policy's share of it.

Usage (from the repo root, MUJOCO_GL=egl on a machine without a display):
    MUJOCO_GL=egl HF_HUB_OFFLINE=1 .venv/bin/python benchmarks/bench_eval_step.py
    ... --task door-close-v3 --steps 50 --preset compact --solver ddim --pad_steps 20
"""

from __future__ import annotations

import argparse
import os
import sys
import time

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import torch  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_speed import make_pad, pad_obs  # noqa: E402


def env_costs(task: str, steps: int) -> tuple[float, float]:
    """Seconds per env.step (with its observation render) and per extra render (the video's)."""
    from lerobot.envs.configs import MetaworldEnv
    from lerobot.envs.factory import make_env

    envs = make_env(MetaworldEnv(task=task), n_envs=1)
    env = next(iter(next(iter(envs.values())).values()))
    env.reset(seed=0)
    action = np.zeros((1, 4), dtype=np.float32)
    start = time.perf_counter()
    for _ in range(steps):
        env.step(action)
    step_s = (time.perf_counter() - start) / steps
    start = time.perf_counter()
    for _ in range(steps):
        env.call("render")
    render_s = (time.perf_counter() - start) / steps
    env.close()
    return step_s, render_s


def plan_seconds(preset: str, solver: str, pad_steps: int, actions_per_plan: int, repeats: int) -> float:
    """Seconds per PAD plan at batch 1: one select_action with an empty queue (median of `repeats` after
    a warm-up)."""
    policy = make_pad(preset, None, solver=solver, num_inference_steps=pad_steps, n_action_steps=actions_per_plan)
    policy.eval()
    obs = pad_obs(policy)
    times = []
    for i in range(repeats + 1):
        policy.reset()
        start = time.perf_counter()
        policy.select_action(obs)
        if i:
            times.append(time.perf_counter() - start)
    return float(np.median(times))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", default="button-press-topdown-v3")
    parser.add_argument("--steps", type=int, default=100, help="env steps (and renders) timed")
    parser.add_argument("--preset", default="compact", help="PAD model_size of the plan timed")
    parser.add_argument("--solver", default="dpmsolver++", choices=["ddim", "dpmsolver++", "unipc"])
    parser.add_argument("--pad_steps", type=int, default=10, help="denoising steps per plan (the config's: 10)")
    parser.add_argument("--actions_per_plan", type=int, default=4, help="n_action_steps (the config's: 4)")
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()

    step_s, render_s = env_costs(args.task, args.steps)
    per_plan = args.actions_per_plan
    plan_s = plan_seconds(args.preset, args.solver, args.pad_steps, per_plan, args.repeats)
    policy_s = plan_s / per_plan
    env_total = step_s + render_s
    print(f"torch threads {torch.get_num_threads()}, {args.task}, {args.steps} env steps timed")
    print("| per env step | ms | share |\n|---|---:|---:|")
    total = env_total + policy_s
    for name, s in (("env.step (renders the 480x480 observation)", step_s),
                    ("render for the episode video", render_s),
                    (f"PAD {args.preset} plan, {args.solver} {args.pad_steps}, / {per_plan} actions", policy_s)):
        print(f"| {name} | {1000 * s:.1f} | {s / total:.2f} |")
    print(f"\n500-step episode: env alone {500 * env_total:.0f} s, with the PAD plans {500 * total:.0f} s "
          f"(plan {1000 * plan_s:.0f} ms; preprocessing and lerobot-eval's own bookkeeping not counted)")


if __name__ == "__main__":
    main()
