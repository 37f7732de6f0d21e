"""A tiny generated LeRobotDataset for smoke runs and tests: a point robot reaching a named corner.

The camera sees the robot (a white disc) on a grey table with four coloured corner marks; the instruction
("reach the blue corner", ...) names the goal, which the image alone does not tell. observation.state is
the robot's (x, y) in [-1, 1], action the clipped velocity it is commanded, so both the image and the
language matter, and the future frames are predictable from the current one and the instruction.

Written by lerobot_pad.cli.make_toy_dataset:

    lerobot-pad-make-toy-dataset --dataset.root /tmp/pad_toy --dataset.num_episodes 8
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

CORNERS = {"red": (-0.8, -0.8), "green": (0.8, -0.8), "blue": (-0.8, 0.8), "yellow": (0.8, 0.8)}
COLOURS = {"red": (220, 40, 40), "green": (40, 200, 40), "blue": (40, 80, 230), "yellow": (230, 210, 40)}
TOY_REPO_ID = "local/pad_toy"


def toy_features(image_size: int) -> dict:
    return {
        "observation.image": {
            "dtype": "image",
            "shape": (image_size, image_size, 3),
            "names": ["height", "width", "channels"],
        },
        "observation.state": {"dtype": "float32", "shape": (2,), "names": ["x", "y"]},
        "action": {"dtype": "float32", "shape": (2,), "names": ["vx", "vy"]},
    }


def render(position: np.ndarray, size: int) -> np.ndarray:
    """(size, size, 3) uint8 picture of the table with the robot at `position` in [-1, 1]^2."""
    image = np.full((size, size, 3), 120, dtype=np.uint8)
    ys, xs = np.mgrid[0:size, 0:size]
    def to_pixel(p):
        return ((np.asarray(p) + 1) / 2 * (size - 1))
    for name, corner in CORNERS.items():
        cx, cy = to_pixel(corner)
        image[(np.abs(xs - cx) < size / 12) & (np.abs(ys - cy) < size / 12)] = COLOURS[name]
    rx, ry = to_pixel(position)
    image[(xs - rx) ** 2 + (ys - ry) ** 2 < (size / 10) ** 2] = (250, 250, 250)
    return image


def toy_episode(rng: np.random.Generator, goal: str, length: int, speed: float = 0.12):
    """States, actions of one episode reaching `goal` with a proportional controller plus noise."""
    position = rng.uniform(-0.5, 0.5, size=2)
    target = np.asarray(CORNERS[goal])
    states, actions = [], []
    for _ in range(length):
        action = np.clip((target - position) * 0.5, -speed, speed) + rng.normal(0, 0.005, size=2)
        states.append(position.copy())
        actions.append(action)
        position = np.clip(position + action, -1, 1)
    return np.asarray(states, np.float32), np.asarray(actions, np.float32)


def make_toy_dataset(
    root: str | Path,
    repo_id: str = TOY_REPO_ID,
    episodes: int = 8,
    length: int = 24,
    image_size: int = 48,
    fps: int = 10,
    seed: int = 0,
    overwrite: bool = False,
):
    """Writes the toy dataset at `root` and returns it (a LeRobotDataset)."""
    from lerobot_pad.datasets.writing import write_generated

    rng = np.random.default_rng(seed)
    goals = list(CORNERS)

    def frames(episode: int):
        goal = goals[episode % len(goals)]
        states, actions = toy_episode(rng, goal, length)
        for state, action in zip(states, actions, strict=True):
            yield {
                "observation.image": render(state, image_size),
                "observation.state": state,
                "action": action,
                "task": f"reach the {goal} corner",
            }

    return write_generated(root, repo_id, fps, toy_features(image_size), episodes, frames, overwrite, "toy episodes")
