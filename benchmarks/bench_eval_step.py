#!/usr/bin/env python
"""What lerobot-eval pays per Meta-World env step before any policy runs, next to a PAD plan.

lerobot-eval steps LeRobot's MetaworldEnv, which renders its 480x480 observation in every step, and
renders the env once more per step for the episode video (lerobot-eval records up to 10 episodes;
`max_episodes_rendered` is not a flag). This times both on the env lerobot-eval builds
(`lerobot.envs.factory.make_env`), and, in the same run, one PAD plan at batch 1 of the CPU config's
preset (random weights: the cost does not depend on them) with its solver, spread over the actions a
plan executes (configs/pad_metaworld_cpu.json: compact, DPM-Solver++ 10, 4 actions per plan). The
500-step figures are the floor of a failing episode and the policy's share of it.

With `--checkpoint`, it also runs one whole episode the way lerobot-eval does (LeRobot's own `rollout`,
the policy and processors loaded as lerobot-eval loads them, the video render after every step) and
splits its wall clock into env.step, video render, select_action and the rest. The render cost depends on
the scene: the zero-action arm of the first part stays at home, a trained arm moves into view.

Usage (from the repo root, MUJOCO_GL=egl on a machine without a display):
    MUJOCO_GL=egl HF_HUB_OFFLINE=1 .venv/bin/python benchmarks/bench_eval_step.py
    ... --task door-close-v3 --steps 50 --preset compact --solver ddim --pad_steps 20
    ... --checkpoint outputs/quickstart_metaworld/train/checkpoints/last/pretrained_model [--seed 1000]
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import torch  # noqa: E402
from common import make_pad, pad_obs, timed_into  # noqa: E402

from lerobot_pad.diffusion import SOLVERS  # noqa: E402


def env_costs(task: str, steps: int) -> tuple[float, float]:
    """Seconds per env.step (with its observation render) and per extra render (the video's)."""
    from lerobot.envs.factory import make_env

    from lerobot_pad.compat import MetaworldEnvConfig as MetaworldEnv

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
    """Seconds per PAD plan at batch 1: one select_action with an empty queue, under torch.inference_mode
    as lerobot-eval's rollout calls it (median of `repeats` after a warm-up)."""
    policy = make_pad(preset, None, solver=solver, num_inference_steps=pad_steps, n_action_steps=actions_per_plan)
    policy.eval()
    obs = pad_obs(policy)
    times = []
    for i in range(repeats + 1):
        policy.reset()
        start = time.perf_counter()
        with torch.inference_mode():
            policy.select_action(obs)
        if i:
            times.append(time.perf_counter() - start)
    return float(np.median(times))


def episode_split(checkpoint: str, task: str, seed: int, overrides: dict) -> dict[str, float]:
    """Seconds of one lerobot-eval episode of `checkpoint` on `task`, split by where they went."""
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.envs.factory import make_env, make_env_pre_post_processors
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    import lerobot_pad.configuration_pad  # noqa: F401  (registers --policy.type=pad)
    from lerobot_pad.compat import MetaworldEnvConfig as MetaworldEnv
    from lerobot_pad.compat import rollout

    env_cfg = MetaworldEnv(task=task)
    env = next(iter(next(iter(make_env(env_cfg, n_envs=1).values())).values()))
    cfg = PreTrainedConfig.from_pretrained(checkpoint)
    cfg.pretrained_path, cfg.device = checkpoint, "cpu"
    for name, value in overrides.items():  # before the policy is built: its sampler follows cfg.solver
        setattr(cfg, name, value)
    policy = make_policy(cfg, env_cfg=env_cfg).eval()
    pre, post = make_pre_post_processors(
        cfg, pretrained_path=checkpoint, preprocessor_overrides={"device_processor": {"device": "cpu"}}
    )
    env_pre, env_post = make_env_pre_post_processors(env_cfg=env_cfg, policy_cfg=cfg)
    step, video, act = "env.step (renders the observation)", "render for the episode video", "select_action"
    spent = {step: 0.0, video: 0.0, act: 0.0}
    env.step = timed_into(spent, step, env.step)
    policy.select_action = timed_into(spent, act, policy.select_action)
    render = timed_into(spent, video, lambda e: e.call("render"))
    start = time.perf_counter()
    with torch.no_grad():
        out = rollout(env=env, policy=policy, env_preprocessor=env_pre, env_postprocessor=env_post,
                      preprocessor=pre, postprocessor=post, seeds=[seed], render_callback=render)
    total = time.perf_counter() - start
    env.close()
    done = out["done"][0]
    steps = int(done.float().argmax()) + 1 if done.any() else done.numel()
    return spent | {"rest (LeRobot's preprocessing, processors, bookkeeping)": total - sum(spent.values()),
                    "total": total, "steps": steps, "success": bool(out["success"][0].any())}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", default="button-press-topdown-v3")
    parser.add_argument("--steps", type=int, default=100, help="env steps (and renders) timed")
    parser.add_argument("--preset", default="compact", help="PAD model_size of the plan timed")
    parser.add_argument("--solver", default="dpmsolver++", choices=sorted(SOLVERS))
    parser.add_argument("--pad_steps", type=int, default=10, help="denoising steps per plan (the config's: 10)")
    parser.add_argument("--actions_per_plan", type=int, default=4, help="n_action_steps (the config's: 4)")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--checkpoint", help="also time one lerobot-eval episode of this pretrained_model folder")
    parser.add_argument("--seed", type=int, default=1000, help="the episode's env seed (lerobot-eval's first: 1000)")
    parser.add_argument("--checkpoint_solver", choices=sorted(SOLVERS),
                        help="sample the checkpoint with this solver (default: its own)")
    parser.add_argument("--checkpoint_steps", type=int, help="... and this many steps (default: its own)")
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
    if args.checkpoint:
        overrides = {k: v for k, v in (("solver", args.checkpoint_solver),
                                        ("num_inference_steps", args.checkpoint_steps)) if v}
        split = episode_split(args.checkpoint, args.task, args.seed, overrides)
        total = split.pop("total")
        steps, success = split.pop("steps"), split.pop("success")
        print(f"\none lerobot-eval episode of {args.checkpoint} (seed {args.seed}{', ' if overrides else ''}"
              f"{', '.join(f'{k}={v}' for k, v in overrides.items())}): {steps} steps, "
              f"{'success' if success else 'no success'}, {total:.1f} s")
        print("| part | s | share |\n|---|---:|---:|")
        for name, s in split.items():
            print(f"| {name} | {s:.1f} | {s / total:.2f} |")


if __name__ == "__main__":
    main()
