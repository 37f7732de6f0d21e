"""Is the pose controller good enough? Drive it with perfect predictions and count successes.

For each task and seed, the scripted expert runs one episode in LeRobot's Meta-World env (the raw
metaworld env it wraps, without the 480x480 renders) and its hand poses are kept. The same initial
configuration is then reset and PAD's pose-target controller (`executor=pose_controller`, the authors'
linear motion planner) is given, at every replan, the pose a perfect PAD model would predict: the
expert's pose `frame_interval` frames after the point of its trajectory nearest to the hand. The
success rate of this oracle bounds what pose-target PAD can reach with the controller.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
import torch
from tqdm import tqdm

from lerobot_pad.control.pose_controller import PoseController
from lerobot_pad.diffusion import PadPrediction


class OracleEpisode(NamedTuple):
    expert_success: bool
    expert_steps: int
    oracle_success: bool
    oracle_steps: int  # env steps until success, or the episode limit
    predictions: int


def _reset(env, seed: int) -> np.ndarray:
    """Resets metaworld env `env` as LeRobot's env does: its initial configuration comes from NumPy's global
    generator (LeRobot 0.4.4) or from the env's own, seeded here (0.5+)."""
    np.random.seed(seed)
    env.seed(seed)
    return env.reset(seed=seed)[0]


def run_episode(
    task: str, seed: int, frame_interval: int, max_steps_per_target: int, max_replans: int | None
) -> OracleEpisode:
    """One expert episode, then the controller following the expert's poses from the same start.

    Args:
        max_steps_per_target: Env steps the controller may spend on one target (the authors': 50).
        max_replans: Predictions per episode (the authors': 20; None: unlimited).
    """
    from lerobot_pad.compat import MetaworldEnv, metaworld_base_env  # imports mujoco: set MUJOCO_GL before

    wrapper = MetaworldEnv(task=task, obs_type="pixels_agent_pos")
    env, expert, limit = metaworld_base_env(wrapper), wrapper.expert_policy, wrapper._max_episode_steps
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

        controller = PoseController(max_steps_per_target=max_steps_per_target, max_replans=max_replans)
        progress = 0  # index of the demo pose last matched: the oracle never goes backwards
        for step in range(1, limit + 1):
            pose = torch.as_tensor(obs[:4], dtype=torch.float32)[None]  # (1, 4), robot units
            if controller.needs_plan(pose):
                distance = np.linalg.norm(demo[progress:, :3] - obs[:3], axis=1)
                progress += int(distance.argmin())
                target = torch.as_tensor(demo[min(progress + frame_interval, len(demo) - 1)])
                controller.set_plan(PadPrediction(poses=target[None, None], image_latents=torch.zeros(1)), pose)
            obs, _, _, _, info = env.step(controller.next_action(pose)[0].numpy())
            if info["success"]:
                return OracleEpisode(expert_success, len(demo) - 1, True, step, int(controller.plans[0]))
        return OracleEpisode(expert_success, len(demo) - 1, False, limit, int(controller.plans[0]))
    finally:
        wrapper.close()


def run_oracle(
    tasks: Sequence[str], episodes: int, seed: int, frame_interval: int, max_steps_per_target: int,
    max_replans: int | None,
) -> list[tuple[str, list[OracleEpisode]]]:
    """`episodes` oracle episodes per task (episode i reset with seed + i), as (task, episodes) rows."""
    rows = []
    with tqdm(total=len(tasks) * episodes, desc="oracle episodes", unit="ep") as bar:
        for task in tasks:
            done = []
            for i in range(episodes):
                done.append(run_episode(task, seed + i, frame_interval, max_steps_per_target, max_replans))
                bar.update()
            rows.append((task, done))
    return rows


def oracle_table(
    rows: list[tuple[str, list[OracleEpisode]]], frame_interval: int, max_steps_per_target: int,
    max_replans: int | None,
) -> str:
    """The rows of run_oracle as a Markdown table, after a line saying what the oracle was given."""
    given = (
        f"\nperfect pose predictions {frame_interval} frames ahead, at most {max_steps_per_target} "
        f"steps per target, {max_replans or 'unlimited'} predictions per episode\n"
    )
    header = (
        "| task | episodes | expert successes | controller + oracle poses | steps: expert / oracle (mean) "
        "| predictions (mean) |"
    )
    lines = [given, header, "|---|---:|---:|---:|---:|---:|"]
    for task, eps in rows:
        lines.append(
            f"| {task} | {len(eps)} | {sum(e.expert_success for e in eps)} | {sum(e.oracle_success for e in eps)} "
            f"| {np.mean([e.expert_steps for e in eps]):.0f} / {np.mean([e.oracle_steps for e in eps]):.0f} "
            f"| {np.mean([e.predictions for e in eps]):.1f} |"
        )
    return "\n".join(lines)
