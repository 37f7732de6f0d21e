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

from lerobot.datasets.lerobot_dataset import LeRobotDataset

from lerobot_pad.compat import resume_dataset
from lerobot_pad.datasets.interrupts import InterruptGuard
from lerobot_pad.datasets.metaworld.config import CollectConfig
from lerobot_pad.datasets.metaworld.recording import EpisodeRequest, record_slots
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
from lerobot_pad.metaworld.rendering import check_rendering
from lerobot_pad.metaworld.scene import record_scene, recorded_scene
from lerobot_pad.metaworld.tasks import ALL_TASKS, resolve_tasks, task_instruction

logger = logging.getLogger(__name__)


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
    features = metaworld_features(config.image_size, config.video, config.depth)
    instructions = {task: task_instruction(task, config.instruction) for task in tasks}

    existing = open_existing_dataset(config.dataset.repo_id, root, features)
    if existing is not None and (found := recorded_scene(root)) != config.scene:
        raise CollectionError(
            f"{root} holds demos rendered in the {found} scene; --scene {config.scene} would mix two "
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
        dataset = resume_dataset(config.dataset.repo_id, root, config.image_writer_threads)
    else:
        if root_existed:  # empty, or a dataset without episodes (left by a killed run)
            shutil.rmtree(root)
        dataset = create_dataset(config.dataset.repo_id, root, features, config.image_writer_threads)
        record_scene(root, config.scene)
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
    with InterruptGuard() as guard, ProgressBars(summary, enabled=not config.no_progress) as progress:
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
