"""What a collection run did: per-task tallies, the final report, and the progress bars showing them live."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from tqdm import tqdm

from lerobot_pad.datasets.metaworld.recording import RecordedEpisode, SlotResult

if TYPE_CHECKING:
    from typing_extensions import Self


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


class ProgressBars:
    """tqdm bars for tasks, episodes (with success/failure counts) and saved frames (with their rate)."""

    def __init__(self, summary: CollectionSummary, enabled: bool):
        self.summary = summary
        self.enabled = enabled

    def __enter__(self) -> Self:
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
