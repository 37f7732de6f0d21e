"""One row per Meta-World episode that lerobot-eval runs: task, episode, the initial state (hand, gripper,
objects and goal positions as the simulator set them at reset), success, steps and return, appended to a
JSON-lines file as each episode ends.

The initial states make pairing checkable: two policies evaluated with the same lerobot-eval seed face
the same episodes only if their rows' initial states are equal (on LeRobot 0.4.4 Meta-World draws them
from NumPy's global stream, seeded once per lerobot-eval call, so the task list and order matter too)."""

from __future__ import annotations

import contextlib
import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from lerobot_pad import compat


def initial_state(env: Any) -> list[float]:
    """The state a Meta-World reset drew: hand xyz, gripper opening, two objects' position and quaternion
    (18 values, the current half of Meta-World's observation) and the goal position (3)."""
    base = compat.metaworld_base_env(env)
    state = [*base._get_curr_obs_combined_no_goal(), *getattr(base, "_target_pos", ())]
    return [round(float(v), 6) for v in state]


@contextlib.contextmanager
def episode_log(path: Path) -> Iterator[Path]:
    """While open, every LeRobot Meta-World env in this process appends one row per episode to `path`
    (created or appended to). An episode still open when the block ends is written with `ended: false`."""
    env_class = compat.MetaworldEnv
    reset, step, close = env_class.reset, env_class.step, env_class.close
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    open_rows: dict[int, dict[str, Any]] = {}
    counts: dict[str, int] = {}
    out = path.open("a")

    def finish(env: Any, ended: bool) -> None:
        row = open_rows.pop(id(env), None)
        if row is not None:
            out.write(json.dumps({**row, "ended": ended}) + "\n")
            out.flush()

    def logged_reset(self, *args, **kwargs):
        finish(self, ended=False)
        result = reset(self, *args, **kwargs)
        task = self.task
        open_rows[id(self)] = {"task": task, "episode": counts.get(task, 0), "seed": kwargs.get("seed"),
                               "initial_state": initial_state(self), "success": False, "steps": 0,
                               "return": 0.0}
        counts[task] = counts.get(task, 0) + 1
        return result

    def logged_step(self, action):
        observation, reward, terminated, truncated, info = step(self, action)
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


def read_episodes(path: Path) -> list[dict[str, Any]]:
    """The rows of an episode log, in the order the episodes ended."""
    return [json.loads(line) for line in Path(path).read_text().splitlines() if line.strip()]
