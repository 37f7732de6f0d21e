"""Collect Meta-World expert demonstrations into a LeRobotDataset, through LeRobot's own Meta-World env.

Each episode steps `lerobot.envs.metaworld.MetaworldEnv`, built as `lerobot-eval --env.type=metaworld`
builds it, with the task's scripted expert (`env.expert_policy`), so the dataset holds what lerobot-eval
later shows a policy: the env's `pixels` (the corner2 camera, moved and rotated 180 degrees by LeRobot's
env, 480x480) as `observation.image`, its `agent_pos` (the raw observation's first 4 values: hand xyz and
gripper opening) as `observation.state`, and the 4-d action in [-1, 1] the env executes. The features
and the task strings are those of the public dataset lerobot/metaworld_mt50, at the env's 80 fps.

    lerobot-pad-collect-metaworld --tasks easy --root data/metaworld_easy
    lerobot-pad-collect-metaworld --tasks reach-v3,push-v3 --episodes_per_task 5 --image_size 256 \\
        --instruction paper --root data/metaworld_two

Workers render episodes (rendering is the bottleneck) and hand whole episodes to the main process, the
only one writing the dataset. Rerunning a command with the same --root continues it: each task gets only
its missing episodes. Ctrl-C or SIGTERM stops after the episode being written and leaves a dataset that
loads; only SIGKILL can leave a broken one.
"""

from __future__ import annotations

import argparse
import functools
import itertools
import logging
import multiprocessing
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
import warnings
from collections import deque
from collections.abc import Iterator
from contextlib import closing, contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.datasets.utils import DEFAULT_FEATURES, load_info
from lerobot.envs.configs import MetaworldEnv as MetaworldEnvConfig
from lerobot.utils.constants import ACTION, HF_LEROBOT_HOME, OBS_ENV_STATE, OBS_IMAGE, OBS_STATE, REWARD
from lerobot.utils.utils import SuppressProgressBars, init_logging
from PIL import Image
from tqdm import tqdm

from lerobot_pad.datasets.interrupts import InterruptGuard
from lerobot_pad.metaworld.rendering import RenderingUnavailableError, check_rendering
from lerobot_pad.metaworld.tasks import (
    ALL_TASKS,
    INSTRUCTION_SOURCES,
    TASK_NAME_TO_ID,
    InstructionSource,
    UnknownTaskError,
    resolve_tasks,
    task_instruction,
)

if TYPE_CHECKING:
    from lerobot.envs.metaworld import MetaworldEnv

# lerobot.envs.metaworld (and with it metaworld and mujoco) is imported only where an env is built, after
# `check_rendering`: mujoco fixes its OpenGL backend on import, and fails there when it is missing.

DEFAULT_REPO_ID = "local/metaworld_mt50_pad"
ROBOT_TYPE = "metaworld"  # as in lerobot/metaworld_mt50
SUCCESS = "next.success"
TASK_ID = "task_id"

# What lerobot-eval declares for this env: the frame rate and the (H, W, 3) size of `pixels`.
ENV_FPS: int = MetaworldEnvConfig().fps
ENV_IMAGE_SIZE: int = MetaworldEnvConfig().features["pixels/top"].shape[0]

logger = logging.getLogger(__name__)


class CollectionError(RuntimeError):
    """A problem with the collector's input or surroundings, with a message that says how to fix it."""


class DatasetMismatchError(CollectionError):
    """The output folder holds something this run must not append to."""


def metaworld_features(image_size: int, video: bool = False) -> dict[str, dict[str, Any]]:
    """The dataset features, those of lerobot/metaworld_mt50 with (H, W, 3) images of `image_size`.

    observation.environment_state is the env's raw 39-d observation (what the scripted expert reads) and
    task_id LeRobot's Meta-World task id (`TASK_NAME_TO_ID`), which also tells the tasks of a dataset
    apart when several share an instruction.
    """
    return {
        OBS_IMAGE: {
            "dtype": "video" if video else "image",
            "shape": (image_size, image_size, 3),
            "names": ["height", "width", "channels"],
        },
        OBS_STATE: {"dtype": "float32", "shape": (4,), "names": ["x", "y", "z", "gripper"]},
        OBS_ENV_STATE: {"dtype": "float32", "shape": (39,), "names": None},
        ACTION: {"dtype": "float32", "shape": (4,), "names": ["x", "y", "z", "gripper"]},
        REWARD: {"dtype": "float32", "shape": (1,), "names": None},
        SUCCESS: {"dtype": "bool", "shape": (1,), "names": None},
        TASK_ID: {"dtype": "int16", "shape": (1,), "names": None},
    }


def episode_seed(base_seed: int, task: str, slot: int, attempt: int) -> int:
    """The seed of one attempt at the `slot`-th episode of `task`.

    Seeds depend on the episode's place, not on the run, so a resumed collection records the episodes an
    uninterrupted one would have.
    """
    entropy = [base_seed, TASK_NAME_TO_ID[task], slot, attempt]
    return int(np.random.SeedSequence(entropy).generate_state(1)[0])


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
    """

    image_size: int = ENV_IMAGE_SIZE
    seed: int = 0
    max_episode_steps: int | None = None
    keep_failures: bool = False
    max_attempts: int = 10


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


@functools.cache
def _expert_view_env_class() -> type[MetaworldEnv]:
    """LeRobot's MetaworldEnv, keeping also the raw 39-d observation its scripted expert reads."""
    from lerobot.envs.metaworld import MetaworldEnv

    class ExpertViewMetaworldEnv(MetaworldEnv):
        raw_observation: np.ndarray

        def _format_raw_obs(self, raw_obs: np.ndarray) -> dict[str, np.ndarray]:
            self.raw_observation = raw_obs
            return super()._format_raw_obs(raw_obs)

    return ExpertViewMetaworldEnv


def resize_image(image: np.ndarray, size: int) -> np.ndarray:
    """`image` (H, W, 3) uint8 as (size, size, 3), antialiased bilinear (as PAD resizes its inputs)."""
    if image.shape[:2] == (size, size):
        return image
    return np.asarray(Image.fromarray(image).resize((size, size), Image.Resampling.BILINEAR))


class ExpertRecorder:
    """Records episodes of the scripted expert in LeRobot's Meta-World env, keeping one env at a time."""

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
        frames: dict[str, list[np.ndarray]] = {key: [] for key in ("image", "state", "env", "action")}
        rewards: list[float] = []
        successes: list[bool] = []
        for _ in range(max_steps):
            raw_observation = env.raw_observation
            action = np.clip(env.expert_policy.get_action(raw_observation), -1.0, 1.0).astype(np.float32)
            frames["image"].append(resize_image(observation["pixels"], self.settings.image_size))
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
        )

    def _env_for(self, task: str) -> MetaworldEnv:
        if self._env is None or self._env.task != task:
            self.close()
            # Built with the keyword arguments lerobot-eval passes (obs_type, render_mode).
            self._env = _expert_view_env_class()(task=task, **MetaworldEnvConfig(task=task).gym_kwargs)
        return self._env

    def close(self) -> None:
        if self._env is not None:
            self._env.close()
            self._env = None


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


@dataclass
class TaskTally:
    """Per-task counts of one run."""

    requested: int = 0
    saved: int = 0
    saved_failures: int = 0
    discarded_failures: int = 0
    given_up: int = 0
    done: int = 0  # requests whose result came back


@dataclass
class CollectionSummary:
    """What a collection run did."""

    root: Path
    tasks: dict[str, TaskTally] = field(default_factory=dict)
    frames_saved: int = 0
    env_steps: int = 0
    seconds: float = 0.0
    interrupted: bool = False
    existing_episodes: int = 0
    # When the first result had been handled (start-up of the workers included) and the frames saved then.
    first_result_seconds: float | None = None
    first_result_frames: int = 0

    @property
    def episodes_saved(self) -> int:
        return sum(tally.saved for tally in self.tasks.values())

    @property
    def failures(self) -> int:
        """Failed expert attempts, kept or discarded."""
        return sum(tally.saved_failures + tally.discarded_failures for tally in self.tasks.values())

    def add(self, result: SlotResult) -> None:
        tally = self.tasks[result.request.task]
        tally.done += 1
        tally.discarded_failures += result.discarded_failures
        self.env_steps += result.env_steps
        if result.episode is None:
            tally.given_up += 1

    def add_saved(self, episode: RecordedEpisode) -> None:
        tally = self.tasks[episode.task]
        tally.saved += 1
        tally.saved_failures += not episode.success
        self.frames_saved += episode.num_frames

    def report(self) -> str:
        """A human-readable account: episodes, failures, speed, and what to do next."""
        rate = self.frames_saved / self.seconds if self.seconds > 0 else 0.0
        steps_rate = self.env_steps / self.seconds if self.seconds > 0 else 0.0
        speed = f"Speed: {rate:.1f} saved frames/s, {steps_rate:.1f} env steps/s (failed attempts included)"
        if self.first_result_seconds is not None and self.seconds > self.first_result_seconds:
            steady = (self.frames_saved - self.first_result_frames) / (
                self.seconds - self.first_result_seconds
            )
            speed += f"; {steady:.1f} saved frames/s after the first episode ({self.first_result_seconds:.0f} s in)"
        failures = self.failures
        attempts = sum(t.saved + t.discarded_failures for t in self.tasks.values())
        lines = [
            (
                f"{'Interrupted' if self.interrupted else 'Done'}: {self.episodes_saved} episodes "
                f"({self.frames_saved} frames) saved to {self.root} in {self.seconds:.0f} s, "
                f"{self.existing_episodes} were there before."
            ),
            speed + ".",
            f"Expert: {attempts - failures} successes, {failures} failures over {attempts} attempts.",
        ]
        for task, tally in self.tasks.items():
            if tally.saved_failures or tally.discarded_failures or tally.given_up:
                lines.append(
                    f"  {task}: {tally.saved}/{tally.requested} saved ({tally.saved_failures} of them failed), "
                    f"{tally.discarded_failures} failed attempts discarded, {tally.given_up} episodes given up"
                )
        if self.interrupted or any(t.given_up for t in self.tasks.values()):
            lines.append("Run the same command again to collect the missing episodes.")
        return "\n".join(lines)


def _feature_signature(features: dict[str, dict[str, Any]]) -> dict[str, tuple]:
    return {
        key: (ft["dtype"], tuple(ft["shape"]), ft.get("names"))
        for key, ft in features.items()
        if key not in DEFAULT_FEATURES
    }


def _existing_dataset_info(root: Path, features: dict[str, dict[str, Any]]) -> dict[str, Any] | None:
    """The info.json of the dataset at `root` (None: no dataset there, `root` absent or empty).

    Raises:
        DatasetMismatchError: `root` holds something else, or a dataset with other features or fps.
    """
    if not root.exists() or (root.is_dir() and not any(root.iterdir())):
        return None
    if not (root / "meta" / "info.json").is_file():
        raise DatasetMismatchError(
            f"{root} exists and is not a LeRobot dataset; nothing was written. Pick a new or empty --root."
        )
    info = load_info(root)
    expected, found = _feature_signature(features), _feature_signature(info["features"])
    if expected != found or info["fps"] != ENV_FPS:
        differences = [
            f"{key}: found {found.get(key, 'nothing')}, this run writes {expected.get(key, 'nothing')}"
            for key in sorted(set(expected) | set(found))
            if expected.get(key) != found.get(key)
        ]
        if info["fps"] != ENV_FPS:
            differences.append(f"fps: found {info['fps']}, this run writes {ENV_FPS}")
        raise DatasetMismatchError(
            f"{root} holds a dataset with other features, so this run will not append to it and wrote "
            f"nothing ({'; '.join(differences)}). Rerun with the --image_size / --video it was collected "
            "with, or pick another --root."
        )
    return info


def _saved_episodes_per_task(dataset: LeRobotDataset, instructions: dict[str, str]) -> dict[str, int]:
    """How many episodes of each Meta-World task `dataset` holds, checking their instructions.

    Raises:
        DatasetMismatchError: A task's episodes carry another instruction than this run's.
    """
    frames = dataset.hf_dataset.data  # the arrow table: reading two integer columns loads no image
    episode_of_frame = frames.column("episode_index").to_numpy()
    task_id_of_frame = frames.column(TASK_ID).to_numpy()
    episode_indices, first_frames = np.unique(episode_of_frame, return_index=True)
    task_of_episode = {
        int(episode): ALL_TASKS[int(task_id_of_frame[frame])]
        for episode, frame in zip(episode_indices, first_frames, strict=True)
    }
    counts = dict.fromkeys(ALL_TASKS, 0)
    for episode, labels in zip(
        dataset.meta.episodes["episode_index"], dataset.meta.episodes["tasks"], strict=True
    ):
        task = task_of_episode[episode]
        counts[task] += 1
        if task in instructions and list(labels) != [instructions[task]]:
            raise DatasetMismatchError(
                f"The {task} episodes in {dataset.root} are labelled {list(labels)}, this run would label "
                f"them {instructions[task]!r}; nothing was written. Rerun with the --instruction the dataset "
                "was collected with, or pick another --root."
            )
    return counts


def _write_episode(dataset: LeRobotDataset, episode: RecordedEpisode, instruction: str) -> None:
    task_id = np.array([TASK_NAME_TO_ID[episode.task]], dtype=np.int16)
    for t in range(episode.num_frames):
        dataset.add_frame(
            {
                OBS_IMAGE: episode.images[t],
                OBS_STATE: episode.states[t],
                OBS_ENV_STATE: episode.environment_states[t],
                ACTION: episode.actions[t],
                REWARD: episode.rewards[t : t + 1],
                SUCCESS: episode.successes[t : t + 1],
                TASK_ID: task_id,
                "task": instruction,
            }
        )
    with SuppressProgressBars():  # the per-episode "Map" bars of `datasets` would garble ours
        dataset.save_episode()


def _close_dataset(dataset: LeRobotDataset) -> None:
    """Finishes the image writes, closes the parquet files and drops unsaved frames' temporary images."""
    dataset.stop_image_writer()
    dataset.finalize()
    # Saved episodes' frames live in the parquet files (images) or videos; what is left is temporary.
    shutil.rmtree(dataset.root / "images", ignore_errors=True)


@dataclass
class CollectConfig:
    """A collection run; see `main` for what each field means on the command line."""

    tasks: str
    episodes_per_task: int = 50
    root: str | Path | None = None
    repo_id: str = DEFAULT_REPO_ID
    instruction: InstructionSource = "env"
    workers: int = 2
    video: bool = False
    image_writer_threads: int = 4
    progress: bool = True
    recording: RecordingSettings = field(default_factory=RecordingSettings)

    @property
    def dataset_root(self) -> Path:
        return Path(self.root) if self.root is not None else HF_LEROBOT_HOME / self.repo_id

    def validate(self) -> None:
        """Raises CollectionError naming the bad value."""
        if self.episodes_per_task < 1:
            raise CollectionError(f"--episodes_per_task must be at least 1, got {self.episodes_per_task}.")
        if self.workers < 0:
            raise CollectionError(
                f"--workers must be 0 (record in this process) or more, got {self.workers}."
            )
        if not 8 <= self.recording.image_size <= ENV_IMAGE_SIZE:
            raise CollectionError(
                f"--image_size must be between 8 and {ENV_IMAGE_SIZE} (LeRobot's env renders "
                f"{ENV_IMAGE_SIZE}x{ENV_IMAGE_SIZE}), got {self.recording.image_size}."
            )
        if self.recording.max_episode_steps is not None and self.recording.max_episode_steps < 1:
            raise CollectionError(
                f"--max_episode_steps must be at least 1, got {self.recording.max_episode_steps}."
            )
        if self.recording.max_attempts < 1:
            raise CollectionError(f"--max_attempts must be at least 1, got {self.recording.max_attempts}.")
        if self.instruction not in INSTRUCTION_SOURCES:
            raise CollectionError(
                f"--instruction must be one of {INSTRUCTION_SOURCES}, got {self.instruction!r}."
            )


def collect(config: CollectConfig) -> CollectionSummary:
    """Collects the missing expert episodes of `config.tasks` into the dataset at `config.dataset_root`.

    Checks everything (tasks, settings, rendering, an existing dataset's features and instructions)
    before writing anything. An interrupt (SIGINT, SIGTERM) stops the run after the episode being
    written; the dataset then holds every complete episode and loads, and the summary says
    `interrupted`. Any other error propagates after the same cleanup. A run that saves no episode
    leaves no dataset behind.

    Raises:
        UnknownTaskError: A task or group name is unknown.
        CollectionError: A setting is out of range, rendering does not work, or the output folder holds
            something this run must not append to.
    """
    tasks = resolve_tasks(config.tasks)
    config.validate()
    check_rendering()
    root = config.dataset_root
    features = metaworld_features(config.recording.image_size, config.video)
    instructions = {task: task_instruction(task, config.instruction) for task in tasks}

    existing = _open_existing_dataset(config.repo_id, root, features)
    saved_before = (
        _saved_episodes_per_task(existing, instructions) if existing else dict.fromkeys(ALL_TASKS, 0)
    )
    summary = CollectionSummary(root=root, existing_episodes=existing.num_episodes if existing else 0)
    requests = []
    for task in tasks:
        slots = range(saved_before[task], config.episodes_per_task)
        summary.tasks[task] = TaskTally(requested=len(slots))
        requests += [EpisodeRequest(task, slot) for slot in slots]
    if not requests:
        logger.info(f"{root} already holds {config.episodes_per_task} episodes of each task: nothing to do.")
        return summary

    root_existed = root.exists()
    if existing is not None:
        dataset = existing
        dataset.start_image_writer(num_processes=0, num_threads=config.image_writer_threads)
    else:
        if root_existed:  # empty, or a dataset without episodes (left by a killed run)
            shutil.rmtree(root)
        dataset = LeRobotDataset.create(
            config.repo_id,
            fps=ENV_FPS,
            features=features,
            root=root,
            robot_type=ROBOT_TYPE,
            use_videos=config.video,
            image_writer_threads=config.image_writer_threads,
        )
    try:
        _record_into(dataset, requests, instructions, config, summary)
    finally:
        if existing is None and summary.episodes_saved == 0:  # leave the folder as it was
            shutil.rmtree(root, ignore_errors=True)
            if root_existed:
                root.mkdir()
    return summary


def _open_existing_dataset(
    repo_id: str, root: Path, features: dict[str, dict[str, Any]]
) -> LeRobotDataset | None:
    """The dataset at `root` to append to, None when there is none (or one without episodes).

    Raises:
        DatasetMismatchError: `root` holds something else, a dataset with other features, or one that
            does not load.
    """
    info = _existing_dataset_info(root, features)
    if info is None or info["total_episodes"] == 0:
        return None
    try:
        return LeRobotDataset(repo_id, root=root)
    except Exception as err:
        cause = err
        while cause.__context__ is not None:  # LeRobot tries the Hub when the local files fail to load
            cause = cause.__context__
        raise DatasetMismatchError(
            f"{root} holds a LeRobot dataset that does not load ({type(cause).__name__}: {cause}), probably "
            "left by a run killed with SIGKILL or out of disk; nothing was written. Move it away or pick "
            "another --root."
        ) from err


def _record_into(
    dataset: LeRobotDataset,
    requests: list[EpisodeRequest],
    instructions: dict[str, str],
    config: CollectConfig,
    summary: CollectionSummary,
) -> None:
    """Records `requests` and writes their episodes, whole and one at a time, then closes `dataset`."""
    workers = min(config.workers, len(requests))
    logger.info(
        f"Collecting {len(requests)} episodes of {sum(t.requested > 0 for t in summary.tasks.values())} "
        f"tasks into {dataset.root} with {workers or 'no'} worker processes."
    )
    start = time.perf_counter()
    with InterruptGuard() as guard, _ProgressBars(summary, enabled=config.progress) as progress:
        try:
            with closing(record_slots(requests, config.recording, workers)) as results:
                for result in results:
                    summary.add(result)
                    if result.episode is not None:
                        with guard.deferred():
                            _write_episode(dataset, result.episode, instructions[result.episode.task])
                            summary.add_saved(result.episode)
                    if summary.first_result_seconds is None:
                        summary.first_result_seconds = time.perf_counter() - start
                        summary.first_result_frames = summary.frames_saved
                    progress.update(result)
        except KeyboardInterrupt:
            summary.interrupted = True
        finally:
            with guard.deferred():
                _close_dataset(dataset)
            summary.seconds = time.perf_counter() - start


class _ProgressBars:
    """tqdm bars for tasks, episodes (with success/failure counts) and saved frames (with their rate)."""

    def __init__(self, summary: CollectionSummary, enabled: bool):
        self.summary = summary
        self.enabled = enabled

    def __enter__(self) -> _ProgressBars:
        todo = {task: tally for task, tally in self.summary.tasks.items() if tally.requested}
        disable = not self.enabled
        self.tasks = tqdm(total=len(todo), desc="tasks", unit="task", position=0, disable=disable)
        self.episodes = tqdm(
            total=sum(t.requested for t in todo.values()),
            desc="episodes",
            unit="ep",
            position=1,
            disable=disable,
        )
        self.frames = tqdm(desc="frames", unit="frame", position=2, disable=disable)
        return self

    def update(self, result: SlotResult) -> None:
        tally = self.summary.tasks[result.request.task]
        if tally.done == tally.requested:
            self.tasks.update(1)
        self.tasks.set_postfix_str(result.request.task, refresh=False)
        self.episodes.update(1)
        self.episodes.set_postfix(
            saved=self.summary.episodes_saved, failed=self.summary.failures, refresh=False
        )
        self.frames.update(result.episode.num_frames if result.episode is not None else 0)

    def __exit__(self, *exc_info: object) -> None:
        for bar in (self.frames, self.episodes, self.tasks):
            bar.close()


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="lerobot-pad-collect-metaworld",
        description=(
            "Record Meta-World expert demonstrations through LeRobot's Meta-World env (the pixels, state "
            "and actions lerobot-eval --env.type=metaworld shows a policy) into a LeRobotDataset. "
            "Rerunning with the same --root resumes. MUJOCO_GL defaults to egl."
        ),
    )
    parser.add_argument(
        "--tasks",
        required=True,
        help="Comma-separated Meta-World v3 tasks (reach-v3, ...) or groups: easy, medium, hard, very_hard, "
        "all (or MT50).",
    )
    parser.add_argument(
        "--episodes_per_task", type=int, default=50, help="Episodes each task should have (the paper's 50)."
    )
    parser.add_argument("--root", default=None, help="Dataset folder (default: $HF_LEROBOT_HOME/<repo_id>).")
    parser.add_argument("--repo_id", default=DEFAULT_REPO_ID, help="Repository id recorded in the dataset.")
    parser.add_argument(
        "--seed", type=int, default=0, help="Base seed of the episodes' initial configurations."
    )
    parser.add_argument(
        "--image_size",
        type=int,
        default=ENV_IMAGE_SIZE,
        help=f"Side of observation.image; the env renders {ENV_IMAGE_SIZE}, smaller sizes are downscaled.",
    )
    parser.add_argument(
        "--instruction",
        choices=INSTRUCTION_SOURCES,
        default="env",
        help="Task strings: 'env' = the env's task description, what lerobot-eval gives the policy (and "
        "lerobot/metaworld_mt50 holds); 'paper' = the PAD paper's short instructions (lerobot-eval will "
        "still give the env's description).",
    )
    parser.add_argument(
        "--keep_failures",
        action="store_true",
        help="Keep episodes the expert fails (one attempt each). Default: keep successes only, retrying.",
    )
    parser.add_argument(
        "--max_attempts",
        type=int,
        default=10,
        help="Without --keep_failures: attempts at one episode before giving it up.",
    )
    parser.add_argument(
        "--max_episode_steps",
        type=int,
        default=None,
        help="Cut episodes after this many steps (default: the env's limit, 500). For quick tests.",
    )
    parser.add_argument(
        "--workers",
        type=int,
        default=2,
        help="Processes rendering episodes (0: in the main process). The main process writes the dataset.",
    )
    parser.add_argument(
        "--video",
        action="store_true",
        help="Store observation.image as AV1 video (libsvtav1, lossy) instead of PNG frames. Encoding works "
        "here; decoding needs video_backend='pyav' (e.g. lerobot-train --dataset.video_backend=pyav) because "
        "torchcodec, LeRobot's default decoder, cannot load FFmpeg's libraries on this machine.",
    )
    parser.add_argument(
        "--image_writer_threads",
        type=int,
        default=4,
        help="Threads writing PNG frames (LeRobot's image writer).",
    )
    parser.add_argument("--no_progress", action="store_true", help="Hide the progress bars.")
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of `lerobot-pad-collect-metaworld`; returns the exit status."""
    args = _parser().parse_args(argv)
    os.environ.setdefault("MUJOCO_GL", "egl")
    init_logging()
    # LeRobot's stats of the bool feature next.success (as in lerobot/metaworld_mt50) warn at each episode.
    warnings.filterwarnings("ignore", message="Converting input from bool", category=RuntimeWarning)
    config = CollectConfig(
        tasks=args.tasks,
        episodes_per_task=args.episodes_per_task,
        root=args.root,
        repo_id=args.repo_id,
        instruction=args.instruction,
        workers=args.workers,
        video=args.video,
        image_writer_threads=args.image_writer_threads,
        progress=not args.no_progress,
        recording=RecordingSettings(
            image_size=args.image_size,
            seed=args.seed,
            max_episode_steps=args.max_episode_steps,
            keep_failures=args.keep_failures,
            max_attempts=args.max_attempts,
        ),
    )
    try:
        summary = collect(config)
    except (CollectionError, RenderingUnavailableError, UnknownTaskError) as err:
        print(f"lerobot-pad-collect-metaworld: error: {err}", file=sys.stderr)
        return 2
    print(summary.report())
    return 130 if summary.interrupted else 0


if __name__ == "__main__":
    sys.exit(main())
