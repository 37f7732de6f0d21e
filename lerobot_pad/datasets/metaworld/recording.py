"""Recording expert episodes in LeRobot's own Meta-World env: what a policy sees, frame by frame.

Each episode steps LeRobot's `MetaworldEnv` (`lerobot_pad.compat`), built as `lerobot-eval
--env.type=metaworld` builds it, with the task's scripted expert (`env.expert_policy`): the env's `pixels` (the corner2 camera,
moved and rotated 180 degrees by LeRobot's env, 480x480), its `agent_pos` (hand xyz, gripper opening), the
raw 39-d observation the expert reads, and the 4-d action in [-1, 1] the env executes. Optionally also the
depth seen by the same camera (see `ExpertRecorder`). Episodes are recorded in this process or in a pool
of worker processes (`record_slots`); rendering is the bottleneck.

LeRobot's env module (and with it metaworld and mujoco) is imported only where an env is built, after
`lerobot_pad.metaworld.rendering.check_rendering`: mujoco fixes its OpenGL backend on import, and fails
there when it is missing.
"""

from __future__ import annotations

import functools
import itertools
import multiprocessing
import signal
import warnings
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from PIL import Image

from lerobot_pad.compat import MetaworldEnvConfig, metaworld_base_env
from lerobot_pad.metaworld.constants import DEPTH_FAR, DEPTH_NEAR, ENV_IMAGE_SIZE
from lerobot_pad.metaworld.rendering import close_rendering_env
from lerobot_pad.metaworld.scene import apply_scene
from lerobot_pad.metaworld.tasks import TASK_NAME_TO_ID

if TYPE_CHECKING:
    import mujoco

    from lerobot_pad.compat import MetaworldEnv

# The env's frame rate, as lerobot-eval's config declares it. ENV_IMAGE_SIZE, the side of its square
# `pixels` (480 on every supported line; a test checks it against a render), and the depth range
# (`depth_frame`: the robot and table lie 0.54-1.6 m from the corner2 camera) are plain values.
ENV_FPS: int = MetaworldEnvConfig().fps


def episode_seed(base_seed: int, task: str, slot: int, attempt: int) -> int:
    """The seed of one attempt at the `slot`-th episode of `task`.

    Seeds depend on the episode's place, not on the run, so a resumed collection records the episodes an
    uninterrupted one would have.
    """
    entropy = [base_seed, TASK_NAME_TO_ID[task], slot, attempt]
    return int(np.random.SeedSequence(entropy).generate_state(1)[0])


class BlackFrameError(RuntimeError):
    """The env rendered a frame whose every pixel is 0: its render context was lost."""


@dataclass(frozen=True)
class RecordingSettings:
    """How each episode is recorded; shared by the main process and the workers.

    Args:
        image_size: Side of the recorded images; LeRobot's env renders 480x480, smaller sizes are
            downscaled with an antialiased bilinear filter.
        seed: Base of the episode seeds (see `episode_seed`).
        max_episode_steps: Cut episodes after this many steps (None: the env's limit, 500).
        keep_failures: Keep episodes the expert fails (one attempt per episode) instead of retrying.
        max_attempts: Attempts at one episode before giving it up, when failures are not kept.
        depth: Also record the camera's depth (see `depth_frame`), from the same render as the image.
        scene: How the env renders (`lerobot_pad.metaworld.scene`): "default", the env's own scene, or
            "fast", without shadows, reflections and multisampling; evaluate with the same.
    """

    image_size: int = ENV_IMAGE_SIZE
    seed: int = 0
    max_episode_steps: int | None = None
    keep_failures: bool = False
    max_attempts: int = 10
    depth: bool = False
    scene: str = "default"


@dataclass(frozen=True)
class EpisodeRequest:
    """The `slot`-th episode (0-based) of `task` in the dataset."""

    task: str
    slot: int


@dataclass
class RecordedEpisode:
    """One complete episode, frame t being the observation before action t and what followed it."""

    task: str
    images: np.ndarray  # (T, S, S, 3) uint8
    states: np.ndarray  # (T, 4) float32
    environment_states: np.ndarray  # (T, 39) float32
    actions: np.ndarray  # (T, 4) float32
    rewards: np.ndarray  # (T,) float32
    successes: np.ndarray  # (T,) bool
    depths: np.ndarray | None = None  # (T, S, S) uint8, `depth_frame`s; None when depth is not recorded

    @property
    def num_frames(self) -> int:
        return len(self.actions)

    @property
    def success(self) -> bool:
        return bool(self.successes[-1])


@dataclass
class SlotResult:
    """What recording one requested episode gave.

    Attributes:
        episode: The episode to save; None when every attempt failed and failures are not kept.
        discarded_failures: Failed attempts that were thrown away.
        env_steps: Steps taken over all attempts.
    """

    request: EpisodeRequest
    episode: RecordedEpisode | None
    discarded_failures: int
    env_steps: int


def resize_image(image: np.ndarray, size: int) -> np.ndarray:
    """`image` (H, W, 3) uint8 as (size, size, 3), antialiased bilinear (as PAD resizes its inputs)."""
    if image.shape[:2] == (size, size):
        return image
    return np.asarray(Image.fromarray(image).resize((size, size), Image.Resampling.BILINEAR))


def zbuffer_to_metres(zbuffer: np.ndarray, model: mujoco.MjModel) -> np.ndarray:
    """MuJoCo's OpenGL depth buffer as distances along the camera's axis, in metres (float32).

    `zbuffer` is what gymnasium's offscreen viewer reads: 0 at the near clipping plane, 1 at the far one
    (MuJoCo's default `mjDEPTH_ZERONEAR`), the planes at `vis.map.znear` and `vis.map.zfar` times the
    model's extent.
    """
    extent = model.stat.extent
    near, far = model.vis.map.znear * extent, model.vis.map.zfar * extent
    return near / (1.0 - zbuffer * np.float32(1.0 - near / far))


def depth_frame(depth: np.ndarray, size: int) -> np.ndarray:
    """Metric depth (H, W) as the recorded (size, size) uint8 frame.

    The value is round(255 * clip((depth - DEPTH_NEAR) / (DEPTH_FAR - DEPTH_NEAR), 0, 1)): linear in the
    distance, 6.3 mm a step; LeRobotDataset gives it back divided by 255, in [0, 1]. The [0, 1] map is
    downscaled with the filter of `resize_image`, so depth pixel (i, j) covers what RGB pixel (i, j) does.
    """
    unit = np.clip((depth - DEPTH_NEAR) / (DEPTH_FAR - DEPTH_NEAR), 0.0, 1.0).astype(np.float32)
    if unit.shape != (size, size):
        unit = np.asarray(Image.fromarray(unit).resize((size, size), Image.Resampling.BILINEAR))
    return np.round(unit * 255).astype(np.uint8)


@functools.cache
def _expert_view_env_class() -> type[MetaworldEnv]:
    """LeRobot's MetaworldEnv, keeping also the raw 39-d observation its scripted expert reads (and the
    depth buffer of its renders)."""
    from lerobot_pad.compat import MetaworldEnv

    class ExpertViewMetaworldEnv(MetaworldEnv):
        """With `depth=True` its observations also hold "depth": metres, (480, 480) float32, flipped as
        "pixels" is, rendered in the same pass (one offscreen viewer reads both buffers)."""

        raw_observation: np.ndarray
        _zbuffer: np.ndarray | None = None  # of the last render, as gymnasium reads it (rows top-down)

        def __init__(self, *args: Any, depth: bool = False, **kwargs: Any):
            super().__init__(*args, **kwargs)
            base = metaworld_base_env(self)
            if depth:  # before any render, so gymnasium opens the one viewer that reads both buffers
                base.render = self._render_keeping_zbuffer

        def _render_keeping_zbuffer(self) -> np.ndarray:
            rgb, self._zbuffer = self._env.mujoco_renderer.render("rgbd_tuple")
            return rgb  # the image "rgb_array" gives: same viewer code, same camera and scene

        def _format_raw_obs(self, raw_obs: np.ndarray) -> dict[str, np.ndarray]:
            self.raw_observation = raw_obs
            observation = super()._format_raw_obs(raw_obs)  # renders
            if self._zbuffer is not None:
                depth = zbuffer_to_metres(self._zbuffer, self._env.model)
                if self.camera_name == "corner2":  # LeRobot's env flips this camera's pixels so
                    depth = np.flip(depth, (0, 1))
                observation["depth"] = depth
            return observation

    return ExpertViewMetaworldEnv


class ExpertRecorder:
    """Records episodes of the scripted expert in LeRobot's Meta-World env, keeping one env at a time.

    With `settings.depth` each frame also gets the camera's depth, read from the render that gave its
    image (no second render: the cost is the depth buffer's read-out and conversion, a few ms).
    """

    def __init__(self, settings: RecordingSettings):
        self.settings = settings
        self._env: MetaworldEnv | None = None

    def record_slot(self, request: EpisodeRequest) -> SlotResult:
        """Records `request`: once when failures are kept, else until the expert succeeds."""
        attempts = 1 if self.settings.keep_failures else self.settings.max_attempts
        env_steps = 0
        for attempt in range(attempts):
            seed = episode_seed(self.settings.seed, request.task, request.slot, attempt)
            episode = self.record_episode(request.task, seed)
            env_steps += episode.num_frames
            if episode.success or self.settings.keep_failures:
                return SlotResult(request, episode, discarded_failures=attempt, env_steps=env_steps)
        return SlotResult(request, None, discarded_failures=attempts, env_steps=env_steps)

    def record_episode(self, task: str, seed: int) -> RecordedEpisode:
        """One expert episode of `task`, until success, the env's time limit or `max_episode_steps`."""
        env = self._env_for(task)
        # LeRobot's env unfreezes metaworld's random initial configuration, which metaworld then draws
        # from NumPy's global generator (the seed given to reset does not reach it): seed that one.
        np.random.seed(seed)
        observation, _ = env.reset(seed=seed)
        max_steps = env._max_episode_steps  # what lerobot-eval reads too
        if self.settings.max_episode_steps is not None:
            max_steps = min(max_steps, self.settings.max_episode_steps)
        size = self.settings.image_size
        frames: dict[str, list[np.ndarray]] = {k: [] for k in ("image", "depth", "state", "env", "action")}
        rewards: list[float] = []
        successes: list[bool] = []
        for _ in range(max_steps):
            raw_observation = env.raw_observation
            action = np.clip(env.expert_policy.get_action(raw_observation), -1.0, 1.0).astype(np.float32)
            if not observation["pixels"].any():  # no Meta-World view is black: a demo must not be
                raise BlackFrameError(
                    f"Frame {len(frames['image'])} of a {task} episode (seed {seed}) rendered all black: MuJoCo's "
                    "render context was lost, and this episode was not saved. Rerun the same command (it keeps "
                    "the complete episodes and records the rest); if it happens again, report it with your MUJOCO_GL "
                    "and mujoco version."
                )
            frames["image"].append(resize_image(observation["pixels"], size))
            if self.settings.depth:
                frames["depth"].append(depth_frame(observation["depth"], size))
            frames["state"].append(observation["agent_pos"])
            frames["env"].append(raw_observation)
            frames["action"].append(action)
            observation, reward, terminated, truncated, info = env.step(action)
            rewards.append(float(reward))
            successes.append(bool(info["is_success"]))
            if terminated or truncated:
                break
        return RecordedEpisode(
            task=task,
            images=np.stack(frames["image"]),
            states=np.stack(frames["state"]).astype(np.float32),
            environment_states=np.stack(frames["env"]).astype(np.float32),
            actions=np.stack(frames["action"]),
            rewards=np.asarray(rewards, dtype=np.float32),
            successes=np.asarray(successes, dtype=bool),
            depths=np.stack(frames["depth"]) if self.settings.depth else None,
        )

    def _env_for(self, task: str) -> MetaworldEnv:
        if self._env is None or self._env.task != task:
            self.close()
            # Built with the keyword arguments lerobot-eval passes (obs_type, render_mode).
            gym_kwargs = MetaworldEnvConfig(task=task).gym_kwargs
            self._env = _expert_view_env_class()(task=task, depth=self.settings.depth, **gym_kwargs)
            apply_scene(self._env, self.settings.scene)
        return self._env

    def close(self) -> None:
        if self._env is not None:
            env, self._env = self._env, None
            close_rendering_env(env)


def _silence_expert_warnings() -> None:
    # metaworld's experts ask for more than the env's [-1, 1] and warn at each step; the env clips.
    warnings.filterwarnings("ignore", message=r"Constant\(s\) may be too high")


_worker_recorder: ExpertRecorder | None = None


def _start_worker(settings: RecordingSettings) -> None:
    """Pool initializer: the main process handles Ctrl-C (and stops the pool)."""
    global _worker_recorder
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _silence_expert_warnings()
    _worker_recorder = ExpertRecorder(settings)


def _record_in_worker(request: EpisodeRequest) -> SlotResult:
    assert _worker_recorder is not None, "_start_worker did not run"
    return _worker_recorder.record_slot(request)


def record_slots(
    requests: list[EpisodeRequest], settings: RecordingSettings, workers: int
) -> Iterator[SlotResult]:
    """The results of `requests`, in order, recorded by `workers` processes (0: in this process).

    At most two requests per worker are under way or waiting to be consumed, which bounds the episodes
    held in memory. Close the iterator (e.g. `contextlib.closing`) to stop the workers early.
    """
    if workers == 0:
        _silence_expert_warnings()
        recorder = ExpertRecorder(settings)
        try:
            for request in requests:
                yield recorder.record_slot(request)
        finally:
            recorder.close()
        return

    # spawn: a fresh interpreter per worker, with its own OpenGL context and no copied threads.
    pool = multiprocessing.get_context("spawn").Pool(workers, _start_worker, (settings,))
    try:
        queued = iter(requests)
        pending = deque(
            pool.apply_async(_record_in_worker, (request,))
            for request in itertools.islice(queued, 2 * workers)
        )
        while pending:
            result = pending.popleft().get()
            for request in itertools.islice(queued, 1):
                pending.append(pool.apply_async(_record_in_worker, (request,)))
            yield result
    finally:
        pool.terminate()
        pool.join()
