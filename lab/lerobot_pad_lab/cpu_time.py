"""CPU time as the budget of a training run: the CPU seconds of a process and all its descendants (a
lerobot-train and its data workers), the ledger of checkpoints a run saved at CPU-time marks, and the
checkpoint of each run at an equal CPU budget.

A run's CPU seconds do not count the time it waited for a core, but what else runs on the machine still
changes what a CPU second computes (shared caches and memory; seen in docs/results.md), so each
checkpoint also records how many cores other processes kept busy, and the hypervisor took, since the
previous one."""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from dataclasses import fields as dataclass_fields
from pathlib import Path

from lerobot_pad.atomic import write_text

LEDGER = "cpu_time.json"  # in a training run's output_dir
# lerobot-pad-train's CPU-time flags (lerobot_pad_lab.cli.train), named here for the commands that pass them
MARKS_FLAG = "--checkpoint_cpu_minutes"  # the CPU minutes at which checkpoints are cut
SPEED_FLAG = "--cpu_speed"  # this machine's CPU seconds per reference second
BEFORE_FLAG = "--cpu_minutes_before"  # CPU minutes spent before the run (a pretraining it starts from)
RESUME_FLAG = "--resume_cpu_minutes"  # CPU minutes between resume points
CADENCE_FLAGS = (RESUME_FLAG, MARKS_FLAG, SPEED_FLAG)  # what a resumed run is given again beside its config
_TICK = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100


def _stat(pid: int) -> tuple[int, float] | None:
    """(parent pid, utime + stime + cutime + cstime in seconds) of a live process, None if it is gone.
    cutime/cstime hold the time of descendants already waited for, which are no longer listed."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except (FileNotFoundError, ProcessLookupError, PermissionError):
        return None
    fields = text[text.rindex(")") + 2:].split()  # after "pid (comm) ": state ppid ... (man 5 proc)
    return int(fields[1]), sum(int(f) for f in fields[11:15]) / _TICK


def tree_cpu_seconds(pid: int | None = None) -> float:
    """CPU seconds (user + system) of process `pid` (default: this one) and every descendant, living or
    ended: the living are read from /proc, the ended are in their parents' cutime/cstime."""
    root = os.getpid() if pid is None else pid
    if not Path("/proc").is_dir():  # not Linux: this process and its waited-for children only
        if pid not in (None, os.getpid()):
            raise OSError("tree_cpu_seconds of another process needs Linux's /proc")
        t = os.times()
        return t.user + t.system + t.children_user + t.children_system
    stats = {int(p.name): s for p in Path("/proc").iterdir() if p.name.isdigit() and (s := _stat(int(p.name)))}
    if root not in stats:
        raise ProcessLookupError(f"no process {root}")
    children: dict[int, list[int]] = {}
    for child, (parent, _) in stats.items():
        children.setdefault(parent, []).append(child)
    total, todo = 0.0, [root]
    while todo:
        current = todo.pop()
        total += stats[current][1]
        todo += children.get(current, [])
    return total


def machine_cpu_seconds(stat: Path = Path("/proc/stat")) -> tuple[float, float] | None:
    """(busy, stolen) CPU seconds of the whole machine since boot, summed over its cores, from /proc/stat:
    busy is user (guest time included), nice, system, irq and softirq time; stolen is time the hypervisor
    gave the machine's virtual cores to something else. None where it cannot be read (not Linux)."""
    try:
        values = stat.read_text().split("\n", 1)[0].split()
    except OSError:
        return None
    if values[:1] != ["cpu"] or len(values) < 9:
        return None
    try:
        user, nice, system, _idle, _iowait, irq, softirq, steal = (int(v) for v in values[1:9])
    except ValueError:
        return None
    return (user + nice + system + irq + softirq) / _TICK, steal / _TICK


@dataclass(frozen=True)
class CpuCheckpoint:
    """A checkpoint a run saved when its CPU time, counted in reference seconds
    (lerobot_pad_lab.cpu_speed), passed `mark_minutes`.

    `data_s`/`update_s`: mean wall seconds per step since the previous checkpoint waiting for the batch
    (loading, preprocessing, logging: everything outside the update) and in LeRobot's update_policy."""

    mark_minutes: float
    step: int
    cpu_s: float
    wall_s: float
    data_s: float
    update_s: float
    checkpoint: str
    cpu_speed: float | None = None  # the machine's CPU seconds per reference second (cpu_s is in reference
    # seconds); None: a ledger written before CPU speeds were measured, on an unknown machine
    other_cores: float | None = None  # mean cores other processes kept busy since the previous checkpoint
    # (in a resumed run: since it resumed); None: not measured
    stolen_cores: float | None = None  # mean cores the hypervisor took meanwhile; None: not measured


LOAD_FIELDS = ("other_cores", "stolen_cores")  # a checkpoint's measured load, absent from older ledgers


@dataclass(frozen=True)
class ResumePoint:
    """A checkpoint saved between marks only to resume from after a cut (lerobot-pad-train
    --resume_cpu_minutes): no mark's, never evaluated; the ledger keeps the newest one."""

    step: int
    cpu_s: float
    wall_s: float
    checkpoint: str
    cpu_speed: float


def read_ledger(output_dir: Path) -> list[CpuCheckpoint]:
    """The checkpoints in `output_dir`/cpu_time.json, oldest first ([] when there is none). Fields this
    version does not know (a newer lerobot-pad-train's) are left out."""
    path = Path(output_dir) / LEDGER
    if not path.exists():
        return []
    return [_known_fields(CpuCheckpoint, row) for row in json.loads(path.read_text())["checkpoints"]]


def read_resume_point(output_dir: Path) -> ResumePoint | None:
    """The newest resume point in `output_dir`/cpu_time.json (None when there is none)."""
    path = Path(output_dir) / LEDGER
    point = json.loads(path.read_text()).get("resume_point") if path.exists() else None
    return _known_fields(ResumePoint, point) if point else None


def _known_fields(record: type, row: dict):
    """`record` (a dataclass) made from a ledger's `row`, leaving out fields a later version added."""
    known = {f.name for f in dataclass_fields(record)}
    return record(**{k: v for k, v in row.items() if k in known})


def write_ledger(output_dir: Path, marks: Sequence[float], rows: Sequence[CpuCheckpoint],
                 resume_point: ResumePoint | None = None) -> None:
    data = {"marks_minutes": list(marks), "checkpoints": [asdict(r) for r in rows],
            "resume_point": asdict(resume_point) if resume_point else None}
    write_text(Path(output_dir) / LEDGER, json.dumps(data, indent=2) + "\n")


def checkpoint_at(rows: Sequence[CpuCheckpoint], minutes: float) -> CpuCheckpoint | None:
    """The newest checkpoint saved within `minutes` of CPU time (None: none that early). A mark's
    checkpoint is saved a few CPU seconds after the mark (at the end of the step that passed it), so a
    checkpoint counts for a mark it was cut for even though its cpu_s is a little above it."""
    within = [r for r in rows if r.mark_minutes <= minutes + 1e-9]
    return max(within, key=lambda r: r.cpu_s) if within else None
