"""Is the pose controller good enough? Drive it with perfect predictions and count successes.

For each task and seed, the scripted expert runs one episode in LeRobot's Meta-World env (the raw
metaworld env it wraps, without the 480x480 renders) and its hand poses are kept. The same initial
configuration is then reset and PAD's pose-target controller (`executor=pose_controller`, the authors'
linear motion planner) is given, at every replan, the pose a perfect PAD model would predict: the
expert's pose `frame_interval` frames after the point of its trajectory nearest to the hand. The
success rate of this oracle bounds what pose-target PAD can reach with the controller:

    python examples/controller_oracle.py --tasks button-press-topdown-v3,drawer-close-v3,door-close-v3
    python examples/controller_oracle.py --tasks easy --max_replans 0   # 0: no cap on predictions
"""

from __future__ import annotations

import argparse
import os
from typing import NamedTuple

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
import torch
from tqdm import tqdm

from lerobot.envs.metaworld import MetaworldEnv
from lerobot_pad.control.executors import PadPrediction
from lerobot_pad.control.pose_controller import PoseController
from lerobot_pad.metaworld.tasks import resolve_tasks


class OracleEpisode(NamedTuple):
    expert_success: bool
    expert_steps: int
    oracle_success: bool
    oracle_steps: int  # env steps until success, or the episode limit
    predictions: int


def _reset(env, seed: int) -> np.ndarray:
    np.random.seed(seed)  # metaworld draws the initial configuration from NumPy's global generator
    return env.reset(seed=seed)[0]


def run_episode(
    task: str, seed: int, frame_interval: int, max_steps_per_target: int, max_replans: int | None
) -> OracleEpisode:
    wrapper = MetaworldEnv(task=task, obs_type="pixels_agent_pos")
    env, expert, limit = wrapper._env, wrapper.expert_policy, wrapper._max_episode_steps
    try:
        obs = _reset(env, seed)
        start, poses, expert_success = obs.copy(), [obs[:4].copy()], False
        for _ in range(limit):
            obs, _, _, _, info = env.step(np.clip(expert.get_action(obs), -1.0, 1.0))
            poses.append(obs[:4].copy())
            if info["success"]:
                expert_success = True
                break
        demo = np.stack(poses)  # (T, 4): hand xyz + gripper opening
        obs = _reset(env, seed)
        if not np.allclose(obs, start):
            raise RuntimeError(f"{task}: resetting with seed {seed} did not give the same initial configuration")

        controller = PoseController()
        controller.max_steps, controller.max_plans = max_steps_per_target, max_replans
        progress = 0  # index of the demo pose last matched: the oracle never goes backwards
        for step in range(1, limit + 1):
            pose = torch.as_tensor(obs[:4], dtype=torch.float32)[None]
            observation = {"observation.state": pose}
            if controller.needs_plan(observation):
                distance = np.linalg.norm(demo[progress:, :3] - obs[:3], axis=1)
                progress += int(distance.argmin())
                target = torch.as_tensor(demo[min(progress + frame_interval, len(demo) - 1)])
                controller.set_plan(PadPrediction(poses=target[None, None], image_latents=torch.zeros(1)), observation)
            obs, _, _, _, info = env.step(controller.next_action(observation)[0].numpy())
            if info["success"]:
                return OracleEpisode(expert_success, len(demo) - 1, True, step, int(controller.plans[0]))
        return OracleEpisode(expert_success, len(demo) - 1, False, limit, int(controller.plans[0]))
    finally:
        wrapper.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tasks", default="button-press-topdown-v3,drawer-close-v3,door-close-v3",
                        help="task names or difficulty groups, comma-separated")
    parser.add_argument("--episodes", type=int, default=5, help="per task")
    parser.add_argument("--seed", type=int, default=1000)
    parser.add_argument("--frame_interval", type=int, default=4, help="as the policy's --policy.frame_interval")
    parser.add_argument("--max_steps_per_target", type=int, default=50, help="the authors': 50")
    parser.add_argument("--max_replans", type=int, default=20, help="the authors': 20; 0 = no cap")
    args = parser.parse_args()
    tasks = resolve_tasks(args.tasks)
    rows = []
    with tqdm(total=len(tasks) * args.episodes, desc="oracle episodes", unit="ep") as bar:
        for task in tasks:
            episodes = []
            for i in range(args.episodes):
                episodes.append(run_episode(task, args.seed + i, args.frame_interval, args.max_steps_per_target,
                                            args.max_replans or None))
                bar.update()
            rows.append((task, episodes))
    print(f"\nperfect pose predictions {args.frame_interval} frames ahead, at most {args.max_steps_per_target} "
          f"steps per target, {args.max_replans or 'unlimited'} predictions per episode\n")
    print("| task | episodes | expert successes | controller + oracle poses | steps: expert / oracle (mean) "
          "| predictions (mean) |")
    print("|---|---:|---:|---:|---:|---:|")
    for task, eps in rows:
        print(f"| {task} | {len(eps)} | {sum(e.expert_success for e in eps)} | {sum(e.oracle_success for e in eps)} "
              f"| {np.mean([e.expert_steps for e in eps]):.0f} / {np.mean([e.oracle_steps for e in eps]):.0f} "
              f"| {np.mean([e.predictions for e in eps]):.1f} |")


if __name__ == "__main__":
    main()
