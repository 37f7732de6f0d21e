"""A collection run: check everything, record the missing episodes, write them one at a time.

Workers render episodes (rendering is the bottleneck) and hand whole episodes to the main process, the
only one writing the dataset. Rerunning a run with the same root continues it: each task gets only its
missing episodes. SIGINT or SIGTERM stops after the episode being written and leaves a dataset that
loads; only SIGKILL can leave a broken one.
"""

from __future__ import annotations

import logging
import shutil
import time
from contextlib import closing
from dataclasses import dataclass, field
from pathlib import Path

from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.utils.constants import HF_LEROBOT_HOME

from lerobot_pad.compat import resume_dataset
from lerobot_pad.datasets.interrupts import InterruptGuard
from lerobot_pad.datasets.metaworld.recording import (
    ENV_IMAGE_SIZE,
    EpisodeRequest,
    RecordingSettings,
    record_slots,
)
from lerobot_pad.datasets.metaworld.summary import CollectionSummary, ProgressBars, TaskTally
from lerobot_pad.datasets.metaworld.writer import (
    CollectionError,
    close_dataset,
    create_dataset,
    metaworld_features,
    open_existing_dataset,
    saved_episodes_per_task,
    write_episode,
)
from lerobot_pad.metaworld.constants import DEFAULT_REPO_ID
from lerobot_pad.metaworld.rendering import check_rendering
from lerobot_pad.metaworld.scene import SCENES, record_scene, recorded_scene
from lerobot_pad.metaworld.tasks import (
    ALL_TASKS,
    INSTRUCTION_SOURCES,
    InstructionSource,
    resolve_tasks,
    task_instruction,
)

logger = logging.getLogger(__name__)


@dataclass
class CollectConfig:
    """A collection run; see `lerobot_pad.cli.collect_metaworld` for what each field means."""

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
        if self.recording.scene not in SCENES:
            raise CollectionError(f"--scene must be one of {SCENES}, got {self.recording.scene!r}.")
        if self.instruction not in INSTRUCTION_SOURCES:
            raise CollectionError(
                f"--instruction must be one of {INSTRUCTION_SOURCES}, got {self.instruction!r}."
            )


def collect(config: CollectConfig) -> CollectionSummary:
    """Collects the missing expert episodes of `config.tasks` into the dataset at `config.dataset_root`.

    Checks everything (tasks, settings, rendering, an existing dataset's features, instructions and scene)
    before writing anything. An interrupt (SIGINT, SIGTERM) stops the run after the episode being
    written; the dataset then holds every complete episode and loads, and the summary says
    `interrupted`. Any other error propagates after the same cleanup. A run that saves no episode
    leaves no dataset behind.

    Raises:
        UnknownTaskError: A task or group name is unknown.
        CollectionError: A setting is out of range, or the output folder holds something this run must
            not append to.
        RenderingUnavailableError: MuJoCo cannot render offscreen here.
    """
    tasks = resolve_tasks(config.tasks)
    config.validate()
    check_rendering()
    root = config.dataset_root
    features = metaworld_features(config.recording.image_size, config.video, config.recording.depth)
    instructions = {task: task_instruction(task, config.instruction) for task in tasks}

    existing = open_existing_dataset(config.repo_id, root, features)
    if existing is not None and (found := recorded_scene(root)) != config.recording.scene:
        raise CollectionError(
            f"{root} holds demos rendered in the {found} scene; --scene {config.recording.scene} would mix two "
            f"pictures in one dataset. Pass --scene {found}, or collect into another --dataset.root."
        )
    saved_before = (
        saved_episodes_per_task(existing, instructions) if existing else dict.fromkeys(ALL_TASKS, 0)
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
        dataset = resume_dataset(config.repo_id, root, config.image_writer_threads)
    else:
        if root_existed:  # empty, or a dataset without episodes (left by a killed run)
            shutil.rmtree(root)
        dataset = create_dataset(config.repo_id, root, features, config.image_writer_threads)
        record_scene(root, config.recording.scene)
    try:
        _record_into(dataset, requests, instructions, config, summary)
    finally:
        if existing is None and summary.episodes_saved == 0:  # leave the folder as it was
            shutil.rmtree(root, ignore_errors=True)
            if root_existed:
                root.mkdir()
    return summary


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
    with InterruptGuard() as guard, ProgressBars(summary, enabled=config.progress) as progress:
        try:
            with closing(record_slots(requests, config.recording, workers)) as results:
                for result in results:
                    summary.add(result)
                    if result.episode is not None:
                        with guard.deferred():
                            write_episode(dataset, result.episode, instructions[result.episode.task])
                            summary.add_saved(result.episode)
                    if summary.first_result_seconds is None:
                        summary.first_result_seconds = time.perf_counter() - start
                        summary.first_result_frames = summary.frames_saved
                    progress.update(result)
        except KeyboardInterrupt:
            summary.interrupted = True
        finally:
            with guard.deferred():
                close_dataset(dataset)
            summary.seconds = time.perf_counter() - start
