"""A generated LeRobotDataset shaped like an SO-100 recording made with `lerobot-record`: two cameras
(`observation.images.front`, `observation.images.wrist`), 30 fps, a 6-d joint state and action named as
LeRobot's SO-100 follower names them, a few instructions. Generated, not downloaded: what a user's own
recording looks like to PAD, for tests and for trying the robot path on a machine without a robot.

The arm moves its joints smoothly from a random start toward the pose its instruction names, the action
being the next commanded joint positions (as a leader arm gives them). The front camera sees the gripper
(a disc placed by the pan and lift joints) and the target's coloured mark; the wrist camera sees the mark
grow as the gripper closes in, and the gripper's opening as a bar. So each camera tells something the
other does not, and the instruction names which mark is the target.

    lerobot-pad-make-toy-dataset --robot so100 --dataset.root /tmp/so100_like --dataset.num_episodes 6
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

SO100_REPO_ID = "local/so100_like"
JOINTS = ("shoulder_pan", "shoulder_lift", "elbow_flex", "wrist_flex", "wrist_roll", "gripper")
CAMERAS = ("observation.images.front", "observation.images.wrist")
# Per instruction: the target joint pose (degrees; gripper 0 closed .. 100 open), the colour of its mark
# and where the mark lies across the front camera's picture (a fraction of its width).
TARGETS = {
    "pick up the red cube": ((-40.0, 30.0, -20.0, 10.0, 0.0, 10.0), (220, 40, 40), 0.2),
    "pick up the blue cube": ((40.0, 30.0, -20.0, 10.0, 0.0, 10.0), (40, 80, 230), 0.8),
    "touch the green pad": ((0.0, 30.0, -50.0, 30.0, 45.0, 80.0), (40, 200, 40), 0.5),
}


def so100_features(height: int, width: int) -> dict:
    joints = [f"{j}.pos" for j in JOINTS]
    image = {"dtype": "image", "shape": (height, width, 3), "names": ["height", "width", "channels"]}
    return {
        **{camera: dict(image) for camera in CAMERAS},
        "observation.state": {"dtype": "float32", "shape": (len(JOINTS),), "names": joints},
        "action": {"dtype": "float32", "shape": (len(JOINTS),), "names": joints},
    }


def render_front(joints: np.ndarray, colour: tuple[int, int, int], mark: float, height: int,
                 width: int) -> np.ndarray:
    """(H, W, 3) uint8: the table seen from the front, the target's mark and the gripper's disc."""
    image = np.full((height, width, 3), 110, dtype=np.uint8)
    ys, xs = np.mgrid[0:height, 0:width]
    target_x = width * mark
    image[(np.abs(xs - target_x) < width / 14) & (np.abs(ys - height * 0.75) < height / 14)] = colour
    x = width * (0.5 + joints[0] / 120.0)  # pan: left / right
    y = height * (0.3 + joints[1] / 67.0)  # lift: down the picture (30 degrees: level with the marks)
    image[(xs - x) ** 2 + (ys - y) ** 2 < (min(height, width) / 12) ** 2] = (245, 245, 245)
    return image


def render_wrist(joints: np.ndarray, target: np.ndarray, colour: tuple[int, int, int], height: int,
                 width: int) -> np.ndarray:
    """(H, W, 3) uint8: the wrist camera's view, the mark growing as the joints near the target and a bar
    as wide as the gripper is open."""
    image = np.full((height, width, 3), 60, dtype=np.uint8)
    ys, xs = np.mgrid[0:height, 0:width]
    closeness = 1.0 - min(1.0, np.abs(joints[:5] - target[:5]).mean() / 60.0)
    half = (0.1 + 0.35 * closeness) * min(height, width)
    image[(np.abs(xs - width / 2) < half) & (np.abs(ys - height / 2) < half)] = colour
    bar = int(width * np.clip(joints[5], 0, 100) / 100.0)
    image[-max(2, height // 12):, :bar] = (230, 230, 230)
    return image


def so100_episode(rng: np.random.Generator, target: np.ndarray, length: int, gain: float = 0.08):
    """States and actions (the next commanded joint positions) of one episode toward `target`."""
    joints = target + rng.uniform(-50.0, 50.0, size=len(JOINTS))
    joints[5] = rng.uniform(20.0, 90.0)
    states, actions = [], []
    for _ in range(length):
        command = joints + gain * (target - joints) + rng.normal(0.0, 0.2, size=len(JOINTS))
        states.append(joints.copy())
        actions.append(command)
        joints = joints + 0.9 * (command - joints)  # the follower lags its command a little
    return np.asarray(states, np.float32), np.asarray(actions, np.float32)


def make_so100_like_dataset(
    root: str | Path,
    repo_id: str = SO100_REPO_ID,
    episodes: int = 6,
    length: int = 60,
    height: int = 48,
    width: int = 64,
    fps: int = 30,
    seed: int = 0,
    overwrite: bool = False,
):
    """Writes the dataset at `root` (images of height x width; an SO-100 records 480 x 640) and returns it."""
    from lerobot_pad.datasets.writing import write_generated

    rng = np.random.default_rng(seed)
    tasks = list(TARGETS)

    def frames(episode: int):
        task = tasks[episode % len(tasks)]
        pose, colour, mark = TARGETS[task]
        target = np.asarray(pose)
        states, actions = so100_episode(rng, target, length)
        for state, action in zip(states, actions, strict=True):
            yield {
                CAMERAS[0]: render_front(state, colour, mark, height, width),
                CAMERAS[1]: render_wrist(state, target, colour, height, width),
                "observation.state": state,
                "action": action,
                "task": task,
            }

    return write_generated(root, repo_id, fps, so100_features(height, width), episodes, frames, overwrite,
                           "so100-like episodes", robot_type="so100_follower")
