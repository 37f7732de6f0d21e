"""One row per Meta-World episode that lerobot-eval runs: task, episode, the initial state (hand, gripper,
objects and goal positions as the simulator set them at reset), success, steps and return, appended to a
JSON-lines file as each episode ends.

The initial states make pairing checkable: two policies evaluated with the same lerobot-eval seed face
the same episodes only if their rows' initial states are equal. On LeRobot 0.4.4 Meta-World draws them
from NumPy's global stream, seeded once per lerobot-eval call, and LeRobot's env resets itself when an
episode succeeds (a draw the next episode would otherwise have made): the episodes a policy faces depend
on its earlier successes. `paired_episodes` makes each start depend on its own seed alone, as LeRobot
0.5+ does."""

from __future__ import annotations

import contextlib
import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from lerobot_pad import compat


def initial_state(env: Any) -> list[float]:
    """The state a Meta-World reset drew: hand xyz, gripper opening, two objects' position and quaternion
    (18 values, the current half of Meta-World's observation) and the goal position (3)."""
    base = compat.metaworld_base_env(env)
    state = [*base._get_curr_obs_combined_no_goal(), *getattr(base, "_target_pos", ())]
    return [round(float(v), 6) for v in state]


@contextlib.contextmanager
def episode_log(path: Path, image_size: int | None = None, scene: str = "default") -> Iterator[Path]:
    """While open, every LeRobot Meta-World env in this process appends one row per episode to `path`
    (created or appended to). An episode still open when the block ends is written with `ended: false`.
    Each row records `image_size`, the side the policy's camera frames were resized to (None: the env's),
    and the `scene` the env rendered (`lerobot_pad.metaworld.scene`)."""
    env_class = compat.MetaworldEnv
    reset, step, close = env_class.reset, env_class.step, env_class.close
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    open_rows: dict[int, dict[str, Any]] = {}
    counts: dict[str, int] = {}
    stepping: set[int] = set()  # envs inside step(): LeRobot's env resets itself there after a success
    out = path.open("a")

    def finish(env: Any, ended: bool) -> None:
        row = open_rows.pop(id(env), None)
        if row is not None:
            out.write(json.dumps({**row, "ended": ended}) + "\n")
            out.flush()

    def logged_reset(self, *args, **kwargs):
        if id(self) in stepping:  # not an episode the rollout runs: its next reset starts one
            return reset(self, *args, **kwargs)
        finish(self, ended=False)
        result = reset(self, *args, **kwargs)
        task = self.task
        open_rows[id(self)] = {"task": task, "episode": counts.get(task, 0), "seed": kwargs.get("seed"),
                               "initial_state": initial_state(self), "success": False, "steps": 0,
                               "return": 0.0, "image_size": image_size, "scene": scene}
        counts[task] = counts.get(task, 0) + 1
        return result

    def logged_step(self, action):
        stepping.add(id(self))
        try:
            observation, reward, terminated, truncated, info = step(self, action)
        finally:
            stepping.discard(id(self))
        row = open_rows.get(id(self))
        if row is not None:
            row["steps"] += 1
            row["return"] = round(row["return"] + float(reward), 6)
            row["success"] = row["success"] or bool(info.get("is_success", False))
            # lerobot-eval's rollout stops an episode at the env's step limit without a truncated flag
            if terminated or truncated or row["steps"] >= getattr(self, "_max_episode_steps", float("inf")):
                finish(self, ended=True)
        return observation, reward, terminated, truncated, info

    def logged_close(self, *args, **kwargs):
        finish(self, ended=False)
        return close(self, *args, **kwargs)

    env_class.reset, env_class.step, env_class.close = logged_reset, logged_step, logged_close
    try:
        yield path
    finally:
        env_class.reset, env_class.step, env_class.close = reset, step, close
        for row in list(open_rows.values()):
            out.write(json.dumps({**row, "ended": False}) + "\n")
        out.close()


@contextlib.contextmanager
def paired_episodes() -> Iterator[None]:
    """While open, a LeRobot Meta-World env reset with a seed seeds NumPy's global stream with it first,
    so that the initial state Meta-World draws from that stream depends on the episode's seed only (LeRobot
    0.4.4; on 0.5+ the env's own seeding already does this, and seeding the stream changes nothing)."""
    env_class = compat.MetaworldEnv
    reset = env_class.reset

    def seeded_reset(self, *args, seed: int | None = None, **kwargs):
        if seed is not None:
            np.random.seed(seed)
        return reset(self, *args, seed=seed, **kwargs)

    env_class.reset = seeded_reset
    try:
        yield
    finally:
        env_class.reset = reset


def read_episodes(path: Path) -> list[dict[str, Any]]:
    """The rows of an episode log, in the order the episodes ended."""
    return [json.loads(line) for line in Path(path).read_text().splitlines() if line.strip()]
