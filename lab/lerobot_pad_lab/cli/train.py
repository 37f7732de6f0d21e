"""lerobot-pad-train: LeRobot's lerobot-train, unchanged, with checkpoints cut on a CPU-time cadence
instead of a step cadence, for comparing policies at equal compute.

    lerobot-pad-train --checkpoint_cpu_minutes=10,20,40 --policy.type=act --dataset.repo_id=... \\
        --output_dir=outputs/train/act

The run saves LeRobot's usual checkpoint (checkpoints/<step>/, `last` moved to it) at the end of the
step during which the CPU time of its process tree (lerobot-train and its data workers) passes each
mark, and ends after the last one. <output_dir>/cpu_time.json lists them: mark, step, CPU and wall
seconds, the mean seconds per step spent waiting for data (`data_s`) and updating (`update_s`), and the
cores other processes kept busy (`other_cores`) and the hypervisor took (`stolen_cores`) since the
previous checkpoint (other load changes what a CPU second computes).
lerobot-train's own --save_freq is ignored; every other flag is lerobot-train's. A run resumed with
`--resume=true` continues its CPU count from its last checkpoint's. lerobot-train's progress bar counts
the CPU minutes toward the last mark (`Training: 12.3/40 CPU-min ... step 1234`) instead of its --steps.

--cpu_speed=F counts the CPU time in the reference machine's seconds: this machine's seconds / F, where
F is what `python -m lerobot_pad_lab.cpu_speed` measures (lerobot-pad-benchmark passes it), so
that a mark buys the same compute on a faster or slower machine. Default 1: this machine's seconds.

--cpu_minutes_before=M counts M reference CPU-minutes already spent on the policy before this run (a
pretraining whose checkpoint `--policy.path` names) into its marks: with M=10 and marks 20,40 the run
checkpoints after 10 and 30 minutes of its own, and its ledger shows the totals.

--resume_cpu_minutes=R also saves, every R CPU-minutes between the marks, a checkpoint to resume from
after a cut (a killed session): it is not a mark, its save's CPU time is not counted, and each one
replaces the one before. `--resume=true` continues with the CPU count of the checkpoint it resumes from
(a mark's or a resume point's), without counting the resumed process's start-up again; `last` left behind
the ledger by a cut is moved to the ledger's newest checkpoint first.
"""

from __future__ import annotations

import functools
import shutil
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from lerobot_pad.cli.flags import answer_help, take_flag
from lerobot_pad_lab.cpu_time import (
    BEFORE_FLAG,
    MARKS_FLAG,
    RESUME_FLAG,
    SPEED_FLAG,
    CpuCheckpoint,
    ResumePoint,
    machine_cpu_seconds,
    read_ledger,
    read_resume_point,
    tree_cpu_seconds,
    write_ledger,
)

NEVER = 2**62  # a save_freq no step reaches
CHECK_SECONDS = 1.0  # how often (wall clock) the CPU time is read


class BudgetSpent(Exception):  # noqa: N818 (not an error: the end of the budget)
    """The last mark's checkpoint is saved: training ends."""


def take_marks(argv: Sequence[str]) -> tuple[list[float], list[str]]:
    """(CPU-minute marks, the other arguments) from `argv`: `--checkpoint_cpu_minutes=10,20,40` or with a
    space; the marks must be positive and increasing."""
    value, rest = take_flag(argv, MARKS_FLAG)
    if value is None:
        raise SystemExit(f"{MARKS_FLAG}=M1,M2,... is required (CPU minutes at which to checkpoint); for a step "
                         "cadence run lerobot-train itself.")
    try:
        marks = [float(v) for v in value.split(",") if v.strip()]
    except ValueError:
        marks = []
    if not marks or any(m <= 0 for m in marks) or marks != sorted(set(marks)):
        raise SystemExit(f"{MARKS_FLAG} takes increasing positive CPU minutes such as 10,20,40; got {value!r}.")
    return marks, rest


class CpuCadence:
    """Hooks on LeRobot's training loop: after each update it reads the process tree's CPU time and,
    past the next mark (or, every `resume_minutes`, a resume point), makes the loop's next save check true
    (save_freq 1) for one step."""

    def __init__(self, marks: Sequence[float], clock=time.monotonic, cpu=tree_cpu_seconds,
                 cpu_speed: float = 1.0, minutes_before: float = 0.0, resume_minutes: float | None = None,
                 machine=machine_cpu_seconds) -> None:
        self.marks, self.clock, self.cpu, self.cpu_speed = list(marks), clock, cpu, cpu_speed
        self.machine = machine  # () -> (busy, stolen) CPU seconds of the whole machine, or None
        self.all_marks = list(marks)
        self.cfg = None
        self.rows: list[CpuCheckpoint] = []
        # reference CPU seconds spent before this process: a pretraining's, or a resumed run's so far
        self.offset = 60.0 * minutes_before
        self.wall_offset = 0.0  # a resumed run's wall seconds so far
        self.excluded = 0.0  # this machine's CPU seconds spent saving resume points: not the run's budget
        self.resume_s = None if resume_minutes is None else 60.0 * resume_minutes
        self.point: ResumePoint | None = None  # the newest resume point
        self.next_point = float("inf")  # the reference CPU seconds of the next resume point
        self.point_due = False
        self.stale: Path | None = None  # a resume point's checkpoint to delete once `last` has moved on
        self.exclude_startup = False  # resumed: this process's start-up is not the run's (the uncut run paid it once)
        self.start = clock()
        self.next_check = self.start
        self.since = (self.start, cpu(), machine())  # (wall, own CPU, machine CPU) where the interval began
        self.due: float | None = None  # the mark whose checkpoint the next save is
        self.done = False
        self.steps = 0
        self.last_cpu_s = self.offset  # the CPU seconds read at the last check, for the progress bar
        self.data_s = self.update_s = 0.0
        self.update_begin = self.start  # when the running update began (set by before_update)
        self.update_end: float | None = None
        self.bar: CpuMinutesBar | None = None  # lerobot-train's progress bar, once the loop has made it

    @property
    def output_dir(self) -> Path:
        return Path(self.cfg.output_dir)

    @property
    def last_link(self) -> Path:
        return self.output_dir / "checkpoints" / "last"

    def configured(self, cfg) -> None:
        """After TrainPipelineConfig.validate: take over save_freq; a resumed run's CPU count continues
        from the checkpoint it resumes from."""
        self.cfg = cfg
        cfg.save_freq = NEVER
        if getattr(cfg, "resume", False):
            self.resume_from(Path(getattr(cfg, "checkpoint_path", None) or self.last_link))
            self.last_cpu_s = self.offset
        if not self.marks:
            print(f"{self.output_dir}: every {MARKS_FLAG} mark is already checkpointed ({self.rows[-1]}); nothing "
                  "to train.", flush=True)
            raise SystemExit(0)
        if self.resume_s is not None:
            self.next_point = self.offset + self.resume_s

    def resume_from(self, checkpoint: Path) -> None:
        """Continue the counts of `checkpoint`, the one LeRobot loads. Given `last` while the ledger names a
        newer checkpoint (the run was cut between that save and LeRobot's move of `last`), `last` is moved
        to it first. Given an older checkpoint, the ledger's rows after it are dropped. With resume points on,
        checkpoint folders the ledger does not name (resume points replaced, a save cut half-way) are deleted."""
        rows, point = read_ledger(self.output_dir), read_resume_point(self.output_dir)
        saved = [*rows, *([point] if point else [])]
        if not saved:
            return  # resumed from a run without a ledger: its CPU time is unknown, counted from here
        newest = max(saved, key=lambda c: c.step)
        if checkpoint.name == "last" and checkpoint.is_symlink() and checkpoint.resolve() != Path(newest.checkpoint).resolve() \
                and (Path(newest.checkpoint) / "training_state").is_dir():
            checkpoint.unlink()
            checkpoint.symlink_to(Path(newest.checkpoint).name)
            print(f"[{MARKS_FLAG[2:]}] {checkpoint} moved to {newest.checkpoint}, the ledger's newest", flush=True)
        name = checkpoint.resolve().name
        step = int(name) if name.isdigit() else newest.step  # LeRobot names a checkpoint by its step
        found = [c for c in saved if c.step == step]
        if not found:
            raise SystemExit(f"{checkpoint} (step {step}) has no CPU count in {self.output_dir / 'cpu_time.json'}: "
                             f"resume from a checkpoint it lists, such as {newest.checkpoint}")
        self.rows = [r for r in rows if r.step <= step]
        self.point = point if point is not None and point.step == step else None
        self.offset, self.wall_offset = found[-1].cpu_s, found[-1].wall_s
        self.exclude_startup = True
        if self.rows:
            self.marks = [m for m in self.marks if m > self.rows[-1].mark_minutes]
        named = {Path(c.checkpoint).name for c in saved} | {name}
        for folder in (self.output_dir / "checkpoints").iterdir():
            if self.resume_s is not None and folder.is_dir() and not folder.is_symlink() and folder.name not in named:
                shutil.rmtree(folder, ignore_errors=True)

    def load_since(self) -> tuple[float | None, float | None]:
        """(cores other processes kept busy, cores the hypervisor took), mean over the wall time since the
        interval began (the previous mark's checkpoint, or this process's start), which then begins again;
        (None, None) where the machine's CPU cannot be read. Both in this machine's CPU seconds, and at
        least 0 (a child reaped between two reads of the process tree, a steal counter that went back)."""
        (wall0, own0, machine0), now, own, machine = self.since, self.clock(), self.cpu(), self.machine()
        self.since = (now, own, machine)
        if machine0 is None or machine is None or now <= wall0:
            return None, None
        other, stolen = (machine[0] - machine0[0]) - (own - own0), machine[1] - machine0[1]
        return round(max(other, 0.0) / (now - wall0), 2), round(max(stolen, 0.0) / (now - wall0), 2)

    def cpu_s(self) -> float:
        """The run's CPU seconds so far, in reference seconds."""
        return self.offset + (self.cpu() - self.excluded) / self.cpu_speed

    def before_update(self) -> None:
        if self.stale is not None and not (self.last_link.exists() and self.last_link.resolve() == self.stale.resolve()):
            shutil.rmtree(self.stale, ignore_errors=True)  # `last` has moved to the checkpoint after it
            self.stale = None
        if self.done:
            raise BudgetSpent
        if self.exclude_startup:  # everything before this process's first update
            self.excluded, self.exclude_startup = self.cpu(), False
        now = self.clock()
        if self.update_end is not None:
            self.data_s += now - self.update_end
        self.update_begin = now

    def after_update(self) -> None:
        now = self.update_end = self.clock()
        self.update_s += now - self.update_begin
        self.steps += 1
        if self.due is None and not self.point_due and now >= self.next_check:
            self.next_check = now + CHECK_SECONDS
            cpu_s = self.last_cpu_s = self.cpu_s()
            passed = [m for m in self.marks if cpu_s >= 60 * m]
            if passed:  # two marks passed in one step (a slow start): one checkpoint for the last
                self.due = passed[-1]
                self.marks = [m for m in self.marks if m > self.due]
                self.cfg.save_freq = 1
            elif cpu_s >= self.next_point:
                self.point_due = True
                self.cfg.save_freq = 1

    def saved(self, step: int, checkpoint_dir: Path, save_cpu: float = 0.0) -> None:
        """After LeRobot saved `checkpoint_dir` at `step` (in `save_cpu` of this machine's CPU seconds)."""
        if self.point_due and self.due is None:
            self.excluded += save_cpu
            self.stale = Path(self.point.checkpoint) if self.point is not None else None
            self.point = ResumePoint(step=int(step), cpu_s=round(self.cpu_s(), 2),
                                     wall_s=round(self.wall_offset + self.clock() - self.start, 2),
                                     checkpoint=str(checkpoint_dir), cpu_speed=self.cpu_speed)
            write_ledger(self.output_dir, self.all_marks, self.rows, self.point)
            print(f"[{RESUME_FLAG[2:]}] resume point: checkpoint {checkpoint_dir} (step {step}, "
                  f"{self.point.cpu_s / 60:.1f} CPU-min)", flush=True)
            self.point_due = False
            self.next_point = self.point.cpu_s + self.resume_s
            self.cfg.save_freq = NEVER
            return
        self.point_due = False
        last_step = self.due is None  # lerobot-train's save after its --steps, before any mark
        if last_step:
            self.due = round(self.cpu_s() / 60, 2)
        n = max(self.steps, 1)
        other, stolen = self.load_since()
        self.rows.append(CpuCheckpoint(
            mark_minutes=self.due, step=int(step), cpu_s=round(self.cpu_s(), 2),
            wall_s=round(self.wall_offset + self.clock() - self.start, 2), data_s=round(self.data_s / n, 4),
            update_s=round(self.update_s / n, 4), checkpoint=str(checkpoint_dir), cpu_speed=self.cpu_speed,
            other_cores=other, stolen_cores=stolen))
        if self.point is not None:  # older than this mark's checkpoint: deleted once `last` moved on
            self.stale, self.point = Path(self.point.checkpoint), None
        if self.resume_s is not None:
            self.next_point = self.rows[-1].cpu_s + self.resume_s
        write_ledger(self.output_dir, self.all_marks, self.rows)
        what = "the run's last step" if last_step else f"{self.due:g} CPU-min"
        print(f"[{MARKS_FLAG[2:]}] {what}: checkpoint {checkpoint_dir} (step {step}, "
              f"{self.rows[-1].cpu_s / 60:.1f} CPU-min, {self.rows[-1].wall_s / 60:.1f} min wall)", flush=True)
        self.steps, self.data_s, self.update_s = 0, 0.0, 0.0
        self.due = None
        self.cfg.save_freq = NEVER
        self.done = not self.marks


class CpuMinutesBar:
    """lerobot-train's "Training" progress bar, in the run's CPU minutes toward its last mark: the loop's
    `update(1)` per step moves it to the CPU time read at the cadence's last check, and its postfix
    shows the step."""

    OWN = ("total", "initial", "unit", "unit_scale", "bar_format", "miniters", "smoothing")  # set by this bar

    def __init__(self, cadence: CpuCadence, make_bar, step: int, **kwargs) -> None:
        self.cadence, self.step = cadence, step
        total = cadence.all_marks[-1]
        kwargs = {k: v for k, v in kwargs.items() if k not in self.OWN}
        # miniters=0: redrawn every tqdm mininterval however little the CPU count moved, so the step stays
        # fresh. smoothing=0: the time left is from the run's mean rate; tqdm's moving average would see only
        # the steps where the CPU count (read every CHECK_SECONDS) jumped, and show a fraction of the time left
        self.bar = make_bar(total=total, initial=min(cadence.last_cpu_s / 60, total), unit="CPU-min", miniters=0,
                            smoothing=0,
                            bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.2f}/{total:g} CPU-min "
                                       "[{elapsed}<{remaining}{postfix}]", **kwargs)
        self.bar.set_postfix_str(f"step {step}", refresh=False)

    def update(self, steps: int = 1) -> None:
        self.step += steps
        self.bar.set_postfix_str(f"step {self.step}", refresh=False)
        self.move_to(self.cadence.last_cpu_s)

    def move_to(self, cpu_s: float) -> None:
        """To `cpu_s` CPU seconds, at most the last mark (its step passes it by a little); tqdm throttles
        the redraw."""
        self.bar.update(min(cpu_s / 60, self.bar.total) - self.bar.n)

    def close(self) -> None:
        self.bar.close()

    def __getattr__(self, name: str):  # anything else the loop may ask of a tqdm bar
        if name == "bar":
            raise AttributeError(name)
        return getattr(self.bar, name)


def install(module, train_config_class, cadence: CpuCadence) -> None:
    """Wraps `module`'s (lerobot.scripts.lerobot_train) update_policy, save_checkpoint and tqdm (for its
    "Training" bar), which its train() looks up when it calls them, and `train_config_class.validate`."""
    update, save, validate = module.update_policy, module.save_checkpoint, train_config_class.validate

    @functools.wraps(update)
    def update_policy(*args, **kwargs):
        cadence.before_update()
        out = update(*args, **kwargs)
        cadence.after_update()
        return out

    @functools.wraps(save)
    def save_checkpoint(checkpoint_dir, step, *args, **kwargs):
        before = cadence.cpu() if cadence.point_due else 0.0
        out = save(checkpoint_dir, step, *args, **kwargs)
        cadence.saved(step, checkpoint_dir, save_cpu=cadence.cpu() - before if cadence.point_due else 0.0)
        return out

    @functools.wraps(validate)
    def validate_and_configure(self, *args, **kwargs):
        out = validate(self, *args, **kwargs)
        cadence.configured(self)
        return out

    module.update_policy, module.save_checkpoint = update_policy, save_checkpoint
    train_config_class.validate = validate_and_configure
    make_bar = getattr(module, "tqdm", None)
    if make_bar is None:
        return

    def training_bar(*args, **kwargs):
        if kwargs.get("desc") != "Training" or args or cadence.cfg is None or "total" not in kwargs:
            return make_bar(*args, **kwargs)
        # LeRobot's bar counts the steps left from the step the run starts at: cfg.steps - total (+ initial)
        step = int(kwargs.get("initial") or 0) + int(cadence.cfg.steps) - int(kwargs["total"])
        try:
            cadence.bar = CpuMinutesBar(cadence, make_bar, step=step, **kwargs)
        except Exception as error:  # noqa: BLE001 (a bar LeRobot asks for differently: its own, not a failed run)
            print(f"[{MARKS_FLAG[2:]}] lerobot-train's bar kept in steps ({type(error).__name__}: {error})", flush=True)
            return make_bar(*args, **kwargs)
        return cadence.bar

    module.tqdm = training_bar


def main(argv: list[str] | None = None) -> None:
    answer_help(sys.argv[1:] if argv is None else argv, __doc__, "lerobot-train")
    from lerobot.configs.train import TrainPipelineConfig
    from lerobot.scripts import lerobot_train

    marks, rest = take_marks(sys.argv[1:] if argv is None else argv)
    speed, rest = take_flag(rest, SPEED_FLAG)
    try:
        cpu_speed = 1.0 if speed is None else float(speed)
    except ValueError:
        cpu_speed = -1.0
    if not cpu_speed > 0:
        raise SystemExit(f"{SPEED_FLAG} takes this machine's CPU seconds per reference second (> 0, e.g. 1.2); "
                         f"got {speed!r}.")
    before, rest = take_flag(rest, BEFORE_FLAG)
    try:
        minutes_before = 0.0 if before is None else float(before)
    except ValueError:
        minutes_before = -1.0
    if not 0 <= minutes_before < marks[0]:
        raise SystemExit(f"{BEFORE_FLAG} takes the CPU minutes spent before this run, at least 0 and below the "
                         f"first mark ({marks[0]:g}); got {before!r}.")
    every, rest = take_flag(rest, RESUME_FLAG)
    try:
        resume_minutes = None if every is None else float(every)
    except ValueError:
        resume_minutes = -1.0
    if resume_minutes is not None and not resume_minutes > 0:
        raise SystemExit(f"{RESUME_FLAG} takes the CPU minutes between resume points (> 0, e.g. 5); got {every!r}.")
    cadence = CpuCadence(marks, cpu_speed=cpu_speed, minutes_before=minutes_before, resume_minutes=resume_minutes)
    install(lerobot_train, TrainPipelineConfig, cadence)
    sys.argv = [sys.argv[0], *rest]  # lerobot-train's draccus parser reads sys.argv
    try:
        lerobot_train.main()
    except BudgetSpent:
        last = cadence.rows[-1]
        if cadence.bar is not None:  # the loop's own close() is skipped when the budget ends it
            cadence.bar.move_to(last.cpu_s)
            cadence.bar.close()
        print(f"[{MARKS_FLAG[2:]}] done: {len(cadence.rows)} checkpoints, the last at step {last.step} "
              f"({last.cpu_s / 60:.1f} CPU-min); see {cadence.output_dir / 'cpu_time.json'}", flush=True)


if __name__ == "__main__":
    main()
