"""The fair comparison's properties: splits that share nothing, one budget for every method, checkpoints
at CPU-time marks (a fake LeRobot loop, then the real lerobot-train), CPU time that counts children,
pinned jobs run in order and resumed, paired evaluation episodes, and tables built from the rows."""

from __future__ import annotations

import contextlib
import io
import json
import os
import resource
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from test_lerobot_eval import SHORT_EVAL, metaworld_checkpoint
from tqdm import std as tqdm_std
from tqdm import tqdm

from lerobot_pad.evaluation.episode_log import read_episodes
from lerobot_pad_lab import protocol
from lerobot_pad_lab.cli.train import CHECK_SECONDS, BudgetSpent, CpuCadence, CpuMinutesBar, install, take_marks
from lerobot_pad_lab.cpu_time import (
    CpuCheckpoint,
    ResumePoint,
    checkpoint_at,
    machine_cpu_seconds,
    read_ledger,
    read_resume_point,
    tree_cpu_seconds,
    write_ledger,
)
from lerobot_pad_lab.jobs import (
    BenchmarkError,
    Job,
    Layout,
    eval_jobs,
    run_jobs,
    train_job,
    trainings_first,
)
from lerobot_pad_lab.protocol import HELDOUT, METHODS, SHARED_FLAGS, TUNING, Budget, TrainingRun
from lerobot_pad_lab.recipe import DEFAULT_TASKS
from lerobot_pad_lab.results import (
    gather,
    heldout_markdown,
    pairing_mismatches,
    winners,
    write_results,
)

BIN = Path(sys.executable).parent


# -- the protocol ------------------------------------------------------------------------------------
def test_the_held_out_split_shares_no_task_or_seed_with_the_tuning_split():
    assert set(TUNING.tasks).isdisjoint(HELDOUT.tasks)
    assert TUNING.eval_seed != HELDOUT.eval_seed
    assert set(TUNING.train_seeds).isdisjoint(HELDOUT.train_seeds)
    assert len(HELDOUT.tasks) >= 4 and len(HELDOUT.train_seeds) >= 3
    assert set(TUNING.tasks) == set(DEFAULT_TASKS.split(","))  # what PAD's CPU config was tuned on
    assert Budget().eval_episodes >= 10


def _flag_values(flags: list[str]) -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    for flag in flags:
        key, _, value = flag.partition("=")
        out.setdefault(key, []).append(value)
    return out


@pytest.mark.parametrize("budget", [Budget(), Budget(image_size=64, batch_size=8, num_workers=0)])
def test_every_method_gets_the_shared_fields_from_the_budget(tmp_path, budget):
    table = protocol.sweeps(budget)
    assert {len(configs) for configs in table.values()} == {6}  # the same tuning budget for every method
    for method in METHODS:  # every method is tried at PAD's pixels and at 48
        assert {protocol.frame_side(c, budget) for c in table[method]} >= {32, 48}, method
    for split in (TUNING, HELDOUT):
        datasets = set()
        for method in METHODS:
            for config in table[method]:
                side = protocol.frame_side(config, budget)
                run = TrainingRun(split, method, config, split.train_seeds[0])
                flags = _flag_values(protocol.train_flags(run, budget, tmp_path / "data", tmp_path / "cfg",
                                                          tmp_path / "out"))
                for key in SHARED_FLAGS:
                    if key not in ("--save_freq", "--policy.latent_cache"):
                        assert len(flags[key]) == 1, (config, key)
                # PAD builds its own latent cache, beside its run; the baselines have none
                assert flags.get("--policy.latent_cache") == ([str(tmp_path / "out.latents")] if method == "pad" else None)
                assert flags["--batch_size"] == [str(budget.batch_size)]
                assert flags["--num_workers"] == [str(budget.num_workers)]
                assert flags["--seed"] == [str(split.train_seeds[0])]
                marks = budget.cpu_minutes if split is HELDOUT else budget.tuning_cpu_minutes
                assert flags["--checkpoint_cpu_minutes"] == [",".join(f"{m:g}" for m in marks)]
                for features in flags.get("--policy.input_features", []):  # the baselines see the stored frames
                    assert json.loads(features)["observation.image"]["shape"] == [3, side, side]
                for resize in flags.get("--policy.resize_shape", []):  # DP resizes to its own side: a no-op
                    assert resize == f"[{side},{side}]"
                folder = split.name if side == budget.image_size else f"{split.name}_{side}"
                assert flags["--dataset.root"] == [str(tmp_path / "data" / folder)], config
                datasets.add((flags["--dataset.root"][0], flags["--dataset.repo_id"][0]))
        assert len(datasets) == len({protocol.frame_side(c, budget) for t in table.values() for c in t})


def test_dp_samples_with_ddim_and_pose_only_pad_predicts_no_frame():
    budget = Budget()
    for flags in protocol.sweeps(budget)["diffusion"].values():
        assert "--policy.noise_scheduler_type=DDIM" in flags
    name, flags = protocol.pose_only("pad_frames2_32", budget)
    assert name == "pad_pose_only_32" and protocol.frame_side(name, budget) == 32
    assert flags[-2:] == ("--policy.n_future_frames=0", "--policy.action_horizon=12")  # 2 frames x 6: its chunk
    assert protocol.pose_only("pad_48", budget)[0] == "pad_pose_only_48"


def test_the_methods_order_rotates_across_seeds():
    runs = protocol.heldout_runs({"pad": "pad_32", "diffusion": "dp_48", "act": "act_32"})
    orders = [[r.config for r in runs if r.seed == seed] for seed in HELDOUT.train_seeds]
    assert len(HELDOUT.train_seeds) == 5 and all(len(o) == 4 for o in orders)
    firsts = [o[0] for o in orders]
    assert set(firsts) == {"pad_32", "dp_48", "act_32", "pad_pose_only_32"}  # each leads a seed
    lasts = [o[-1] for o in orders]
    assert len(set(lasts)) == 4  # and none is always last (beside the others' evaluations)
    tuning = protocol.tuning_runs(Budget())
    assert [r.method for r in tuning if r.seed == 1000][:3] != [r.method for r in tuning if r.seed == 1001][:3]
    assert len(tuning) == 6 * 3 * len(TUNING.train_seeds)


@pytest.mark.parametrize("flag", ["--batch_size=256", "--checkpoint_cpu_minutes=5,80", "--cpu_speed=2"])
def test_a_configuration_may_not_set_what_the_budget_sets(monkeypatch, tmp_path, flag):
    monkeypatch.setattr(protocol, "sweeps", lambda budget: {"act": {"greedy": (flag,)}})
    with pytest.raises(ValueError, match=f"{flag.split('=')[0]} is the budget's"):
        protocol.train_flags(TrainingRun(TUNING, "act", "greedy", 1000), Budget(), tmp_path, tmp_path, tmp_path)


# -- CPU time ----------------------------------------------------------------------------------------
def test_tree_cpu_seconds_counts_children_living_and_ended():
    burn = "import time\nt = time.process_time()\nwhile time.process_time() - t < 0.6: pass\ntime.sleep(30)"
    before = tree_cpu_seconds()
    child = subprocess.Popen([sys.executable, "-c", burn])
    try:
        deadline = time.monotonic() + 30
        while tree_cpu_seconds(child.pid) < 0.6 and time.monotonic() < deadline:
            time.sleep(0.1)
        living = tree_cpu_seconds() - before
        assert living >= 0.55  # the burning child, still alive, counts for this process's tree
    finally:
        child.kill()
        child.wait()
    assert tree_cpu_seconds() - before >= 0.55  # ended and waited for: in this process's cutime


class FakeLeRobotTrain:
    """LeRobot's training loop as far as the cadence sees it: validate, then update_policy, step += 1,
    save when step % cfg.save_freq == 0. Each update costs `cpu_per_step` CPU seconds."""

    def __init__(self, output_dir: Path, cpu_per_step: float, resume: bool = False, cpu_per_save: float = 0.0,
                 cut_at: int | None = None) -> None:
        self.cpu_now, self.cpu_per_step, self.cpu_per_save, self.cut_at = 0.0, cpu_per_step, cpu_per_save, cut_at
        self.cfg = SimpleNamespace(output_dir=output_dir, save_freq=10, resume=resume, steps=10**6)
        self.saved: list[int] = []
        self.tqdm = tqdm  # LeRobot's module imports tqdm's class and makes its bar with it
        self.shown: list[float] = []  # the bar's count after each step

        class Config:
            def validate(self):
                pass

        self.config_class = Config

    def update_policy(self, *args, **kwargs):
        self.cpu_now += self.cpu_per_step
        return None, {}

    def save_checkpoint(self, checkpoint_dir, step, **kwargs):
        self.saved.append(step)
        self.cpu_now += self.cpu_per_save
        checkpoint_dir.mkdir(parents=True)

    def train(self, steps: int, first_step: int = 0) -> None:
        config = self.config_class()
        config.__dict__.update(vars(self.cfg))
        self.cfg = config
        config.validate()
        step = first_step
        self.bar = self.tqdm(total=config.steps - step, desc="Training", unit="step", position=0, leave=True)
        for _ in range(steps):
            if step == self.cut_at:
                raise KeyboardInterrupt  # the session ends
            self.update_policy()
            step += 1
            self.bar.update(1)
            self.shown.append(self.bar.n)
            if step % config.save_freq == 0:
                checkpoints = Path(config.output_dir) / "checkpoints"
                self.save_checkpoint(checkpoint_dir=checkpoints / f"{step:06d}", step=step)
                (checkpoints / "last").unlink(missing_ok=True)  # then LeRobot moves `last` to it
                (checkpoints / "last").symlink_to(f"{step:06d}")


def test_the_cadence_saves_at_each_cpu_mark_and_stops_after_the_last(tmp_path):
    loop = FakeLeRobotTrain(tmp_path, cpu_per_step=7.0)
    clock = iter(range(0, 10**6, 2))
    cadence = CpuCadence([0.5, 1.0], clock=lambda: next(clock), cpu=lambda: loop.cpu_now)
    install(loop, loop.config_class, cadence)
    with pytest.raises(BudgetSpent):
        loop.train(steps=1000)
    # 35 CPU-s after step 5 passes 30 s, 63 after step 9 passes 60 s: LeRobot's own save runs at those steps,
    # not at its save_freq of 10
    assert loop.saved == [5, 9]
    rows = read_ledger(tmp_path)
    assert [(r.mark_minutes, r.step, r.cpu_s) for r in rows] == [(0.5, 5, 35.0), (1.0, 9, 63.0)]
    assert checkpoint_at(rows, 0.5).step == 5 and checkpoint_at(rows, 0.75).step == 5
    assert checkpoint_at(rows, 1.0).step == 9 and checkpoint_at(rows, 0.4) is None

    # resumed from step 9: the CPU count goes on from 63 s, marks already saved are not saved again
    again = FakeLeRobotTrain(tmp_path, cpu_per_step=7.0, resume=True)
    clock2 = iter(range(0, 10**6, 2))
    cadence2 = CpuCadence([0.5, 1.0, 1.5], clock=lambda: next(clock2), cpu=lambda: again.cpu_now)
    install(again, again.config_class, cadence2)
    with pytest.raises(BudgetSpent):
        again.train(steps=1000, first_step=9)
    assert again.saved == [13]  # 63 + 4 x 7 = 91 >= 90
    assert [r.mark_minutes for r in read_ledger(tmp_path)] == [0.5, 1.0, 1.5]


def test_resume_points_between_marks_are_not_counted_and_a_cut_run_resumes_from_the_newest(tmp_path):
    """Marks at 1 and 2 CPU-min, a resume point every 15 CPU-s; each save costs 5 CPU-s, not counted for a
    resume point. Cut after step 12, the run resumes from the point at step 12 with its CPU count."""
    loop = FakeLeRobotTrain(tmp_path, cpu_per_step=7.0, cpu_per_save=5.0, cut_at=13)
    clock = iter(range(0, 10**6, 2))
    cadence = CpuCadence([1.0, 2.0], clock=lambda: next(clock), cpu=lambda: loop.cpu_now, resume_minutes=0.25)
    install(loop, loop.config_class, cadence)
    with pytest.raises(KeyboardInterrupt):
        loop.train(steps=1000)
    assert loop.saved == [3, 6, 9, 12]  # points at 21 and 42 CPU-s, the 1-minute mark at 63, a point at 84
    (row,) = read_ledger(tmp_path)
    assert (row.mark_minutes, row.step, row.cpu_s) == (1.0, 9, 68.0)  # 63 and its own save: the points' are not
    point = read_resume_point(tmp_path)
    assert (point.step, point.cpu_s) == (12, 89.0)
    checkpoints = sorted(p.name for p in (tmp_path / "checkpoints").iterdir())
    assert checkpoints == ["000009", "000012", "last"]  # older resume points deleted once `last` moved on

    again = FakeLeRobotTrain(tmp_path, cpu_per_step=7.0, resume=True)
    clock2 = iter(range(0, 10**6, 2))
    cadence2 = CpuCadence([1.0, 2.0], clock=lambda: next(clock2), cpu=lambda: again.cpu_now, resume_minutes=0.25)
    install(again, again.config_class, cadence2)
    with pytest.raises(BudgetSpent):
        again.train(steps=1000, first_step=12)
    assert again.saved == [15, 17]  # a point at 89 + 21 = 110 CPU-s, the 2-minute mark at 124
    rows = read_ledger(tmp_path)
    assert [(r.mark_minutes, r.step, r.cpu_s) for r in rows] == [(1.0, 9, 68.0), (2.0, 17, 124.0)]
    assert sorted(p.name for p in (tmp_path / "checkpoints").iterdir()) == ["000009", "000017", "last"]


def test_a_run_cut_before_last_moved_goes_on_from_the_ledgers_newest_checkpoint(tmp_path):
    """Cut after the 1-minute mark's save, before LeRobot moved `last` from the resume point at step 4: the
    run goes on from the mark (`last` moved to it), the resume point no ledger names is deleted, and the
    resumed process's start-up (10 CPU-s before its first update) is not counted."""
    for step in ("000004", "000009"):
        (tmp_path / "checkpoints" / step / "training_state").mkdir(parents=True)
    (tmp_path / "checkpoints" / "last").symlink_to("000004")
    row = CpuCheckpoint(1.0, 9, 63.0, 70.0, 0.1, 0.5, str(tmp_path / "checkpoints" / "000009"), cpu_speed=1.0)
    write_ledger(tmp_path, [1.0, 2.0], [row])
    again = FakeLeRobotTrain(tmp_path, cpu_per_step=7.0, resume=True)
    again.cpu_now = 10.0
    clock = iter(range(0, 10**6, 2))
    install(again, again.config_class, CpuCadence([1.0, 2.0], clock=lambda: next(clock), cpu=lambda: again.cpu_now,
                                                   resume_minutes=0.25))
    with pytest.raises(BudgetSpent):
        again.train(steps=1000, first_step=9)
    assert again.saved == [12, 15, 18]  # points at 84 and 105 CPU-s, the 2-minute mark at 63 + 9 x 7 = 126
    rows = read_ledger(tmp_path)
    assert [(r.mark_minutes, r.step, r.cpu_s) for r in rows] == [(1.0, 9, 63.0), (2.0, 18, 126.0)]
    assert rows[1].wall_s > 70  # the wall clock goes on from the mark's too
    assert sorted(p.name for p in (tmp_path / "checkpoints").iterdir()) == ["000009", "000018", "last"]

    # resumed from a checkpoint the ledger has no count of: refused, with the one to use
    (tmp_path / "checkpoints" / "000012" / "training_state").mkdir(parents=True)
    lost = FakeLeRobotTrain(tmp_path, cpu_per_step=7.0, resume=True)
    lost.cfg.checkpoint_path = tmp_path / "checkpoints" / "000012"
    install(lost, lost.config_class, CpuCadence([1.0, 2.0, 3.0], cpu=lambda: lost.cpu_now))
    with pytest.raises(SystemExit, match="000018"):
        lost.train(steps=1, first_step=12)


def test_on_a_slower_machine_a_mark_takes_more_of_its_cpu_seconds(tmp_path):
    """--cpu_speed 2 (the machine takes twice the reference's time): the 0.5-minute mark is cut after 60 of
    its CPU seconds, recorded as 30 reference seconds, with the speed in the ledger."""
    loop = FakeLeRobotTrain(tmp_path, cpu_per_step=7.0)
    clock = iter(range(0, 10**6, 2))
    cadence = CpuCadence([0.5], clock=lambda: next(clock), cpu=lambda: loop.cpu_now, cpu_speed=2.0)
    install(loop, loop.config_class, cadence)
    with pytest.raises(BudgetSpent):
        loop.train(steps=1000)
    assert loop.saved == [9]  # 63 >= 60 machine seconds; at 1.0 it would have been step 5
    (row,) = read_ledger(tmp_path)
    assert (row.mark_minutes, row.cpu_s, row.cpu_speed) == (0.5, 31.5, 2.0)


def test_the_benchmark_measures_the_machine_once_and_passes_its_speed(tmp_path, monkeypatch):
    from lerobot_pad_lab import cpu_speed
    from lerobot_pad_lab.cli import comparison as cli

    calls = []
    monkeypatch.setattr(cpu_speed, "measure_speed", lambda: calls.append(1) or
                        {"cpu_speed": 1.7, "seconds": 2.2, "cpu": cpu_speed.cpu_name(), "workload_version":
                         cpu_speed.WORKLOAD_VERSION})
    assert cli.machine_speed(tmp_path, None) == 1.7 and cli.machine_speed(tmp_path, None) == 1.7
    assert len(calls) == 1  # kept in machine.json for the same processor
    assert cli.machine_speed(tmp_path, 0.9) == 0.9
    layout = Layout(tmp_path, tmp_path / "cfg", BIN, Budget(), cpu_speed=1.7)
    job = train_job(layout, TrainingRun(TUNING, "pad", "pad_32", 1000))
    job.prepare(job)
    assert job.cmd[-2:] == ["--checkpoint_cpu_minutes=10,20", "--cpu_speed=1.7"]
    monkeypatch.undo()
    monkeypatch.setattr(cpu_speed, "workload_seconds", lambda repeats=5: 2 * cpu_speed.REFERENCE_SECONDS)
    assert cpu_speed.measure_speed()["cpu_speed"] == 2.0  # twice the reference's time: speed 2


def test_the_speed_is_measured_until_two_rounds_agree(monkeypatch, capsys):
    """A round slowed from end to end by load on the host does not set the speed: rounds go on until two
    agree, and the best counts; rounds that never agree are reported."""
    from lerobot_pad_lab import cpu_speed

    ref = cpu_speed.REFERENCE_SECONDS
    rounds = iter([1.65 * ref, 0.98 * ref, 1.02 * ref, 5.0 * ref])
    monkeypatch.setattr(cpu_speed, "workload_seconds", lambda repeats=5: next(rounds))
    measured = cpu_speed.measure_speed()
    assert measured["cpu_speed"] == 0.98 and len(measured["rounds"]) == 3
    assert capsys.readouterr().err == ""
    rounds = iter([1.0 * ref, 1.5 * ref, 2.0 * ref, 2.5 * ref])  # load rising throughout: never two alike
    assert cpu_speed.measure_speed(max_rounds=4)["cpu_speed"] == 1.0
    assert "no two rounds" in capsys.readouterr().err
    with pytest.raises(ValueError, match="max_rounds"):
        cpu_speed.measure_speed(max_rounds=1)


def test_the_marks_flag_is_checked():
    assert take_marks(["--checkpoint_cpu_minutes=10,20,40", "--policy.type=act"]) == ([10, 20, 40],
                                                                                      ["--policy.type=act"])
    for bad in (["--checkpoint_cpu_minutes=20,10"], ["--checkpoint_cpu_minutes=ten"], ["--policy.type=act"]):
        with pytest.raises(SystemExit):
            take_marks(bad)


def test_the_training_bar_counts_cpu_minutes_toward_the_last_mark_and_shows_the_step(tmp_path):
    loop = FakeLeRobotTrain(tmp_path, cpu_per_step=7.0)
    clock = iter(range(0, 10**6, 2))
    install(loop, loop.config_class, CpuCadence([0.5, 1.0], clock=lambda: next(clock), cpu=lambda: loop.cpu_now))
    with pytest.raises(BudgetSpent):
        loop.train(steps=1000)
    bar = loop.bar.bar
    # 7 CPU-s a step: the bar follows what the cadence read at its checks (after step 5: 35 s) up to the
    # last mark, which step 9 passed (63 s)
    assert bar.total == 1.0 and bar.unit == "CPU-min" and bar.n == 1.0 and loop.bar.step == 9
    assert loop.shown == pytest.approx([7 * k / 60 for k in range(1, 9)] + [1.0])
    assert "1.00/1 CPU-min" in str(bar) and "step 9" in str(bar)

    # resumed from step 9 at 63 CPU-s toward a third mark: the bar starts there, at LeRobot's step
    again = FakeLeRobotTrain(tmp_path, cpu_per_step=7.0, resume=True)
    clock2 = iter(range(0, 10**6, 2))
    install(again, again.config_class, CpuCadence([0.5, 1.0, 1.5], clock=lambda: next(clock2),
                                                  cpu=lambda: again.cpu_now))
    with pytest.raises(BudgetSpent):
        again.train(steps=1000, first_step=9)
    assert again.bar.bar.total == 1.5 and again.bar.bar.initial == pytest.approx(1.05)
    assert again.bar.step == 13 and again.bar.bar.n == 1.5

    # 15 CPU-s spent before this run (a pretraining): the bar starts there
    before = FakeLeRobotTrain(tmp_path / "adapt", cpu_per_step=7.0)
    clock3 = iter(range(0, 10**6, 2))
    install(before, before.config_class, CpuCadence([0.5], clock=lambda: next(clock3), cpu=lambda: before.cpu_now,
                                                    minutes_before=0.25))
    with pytest.raises(BudgetSpent):
        before.train(steps=1000)
    assert before.bar.bar.initial == 0.25 and before.shown[0] == pytest.approx((15 + 7) / 60)


def test_the_training_bars_time_left_is_the_runs_mean_rate_though_the_cpu_count_moves_in_jumps(monkeypatch):
    now = [0.0]
    monkeypatch.setattr(tqdm_std, "time", lambda: now[0])  # tqdm's clock
    cadence = SimpleNamespace(all_marks=[40.0], last_cpu_s=0.0)
    bar = CpuMinutesBar(cadence, tqdm, step=0, desc="Training", file=io.StringIO(), mininterval=0.1)
    # a step every 0.45 s of wall time, 1.2 CPU-s per wall second, the CPU count read every CHECK_SECONDS
    next_check, step_s, cpu_per_s = CHECK_SECONDS, 0.45, 1.2
    while now[0] < 300:
        now[0] += step_s
        if now[0] >= next_check:
            cadence.last_cpu_s, next_check = cpu_per_s * now[0], now[0] + CHECK_SECONDS
        bar.update(1)
    left = str(bar.bar).split("<")[1].split(",")[0].split(":")  # what the bar shows: [elapsed<[H:]MM:SS, ...]
    bar.close()
    truth = (40 * 60 - cadence.last_cpu_s) / cpu_per_s
    assert sum(int(x) * 60**i for i, x in enumerate(reversed(left))) == pytest.approx(truth, rel=0.05)


class LoadedMachine(FakeLeRobotTrain):
    """The fake loop on a machine where the run waits a quarter of its time for a core (1.25 wall seconds
    per CPU second of its own) while other processes keep `rates[i]` cores busy during its i-th interval
    between marks, and the hypervisor takes a tenth of a core."""

    def __init__(self, output_dir: Path, rates: Sequence[float], **kwargs) -> None:
        super().__init__(output_dir, cpu_per_step=7.0, cpu_per_save=3.0, **kwargs)
        self.rates, self.wall, self.others, self.stolen = list(rates), 0.0, 0.0, 0.0
        self.cadence: CpuCadence | None = None

    def advance(self, cpu: float) -> None:
        wall = 1.25 * cpu
        self.cpu_now += cpu
        self.wall += wall
        self.others += self.rates[len(self.cadence.rows)] * wall
        self.stolen += 0.1 * wall

    def update_policy(self, *args, **kwargs):
        self.advance(self.cpu_per_step)
        return None, {}

    def save_checkpoint(self, checkpoint_dir, step, **kwargs):
        self.saved.append(step)
        self.advance(self.cpu_per_save)
        checkpoint_dir.mkdir(parents=True)

    def machine(self) -> tuple[float, float]:
        return self.cpu_now + self.others + 500.0, self.stolen + 20.0  # since boot: earlier work as well

    def install(self, marks: Sequence[float]) -> None:
        self.cadence = CpuCadence(marks, clock=lambda: self.wall, cpu=lambda: self.cpu_now, cpu_speed=2.0,
                                  resume_minutes=0.25, machine=self.machine)
        install(self, self.config_class, self.cadence)


def test_each_checkpoint_records_the_cores_other_processes_and_the_hypervisor_took(tmp_path):
    loop = LoadedMachine(tmp_path, rates=[1.0, 0.5])
    loop.install([0.5, 1.0])  # reference minutes at speed 2: 60 and 120 CPU-s of this machine
    with pytest.raises(BudgetSpent):
        loop.train(steps=1000)
    rows = read_ledger(tmp_path)
    assert len(loop.saved) > len(rows)  # resume points were saved within the intervals
    # per wall second, in this machine's CPU seconds: one core, then half of one, busy with others
    assert [(r.other_cores, r.stolen_cores) for r in rows] == [(1.0, 0.1), (0.5, 0.1)]

    # resumed (another process): its first interval begins when it starts
    again = LoadedMachine(tmp_path, rates=[0.0, 0.0, 0.25], resume=True)
    again.install([0.5, 1.0, 1.5])
    with pytest.raises(BudgetSpent):
        again.train(steps=1000, first_step=rows[-1].step)
    assert [(r.other_cores, r.stolen_cores) for r in read_ledger(tmp_path)][2] == (0.25, 0.1)

    quiet = FakeLeRobotTrain(tmp_path / "unknown", cpu_per_step=7.0)
    clock = iter(range(0, 10**6, 2))
    install(quiet, quiet.config_class, CpuCadence([0.5], clock=lambda: next(clock), cpu=lambda: quiet.cpu_now,
                                                  machine=lambda: None))  # no /proc/stat
    with pytest.raises(BudgetSpent):
        quiet.train(steps=1000)
    assert [(r.other_cores, r.stolen_cores) for r in read_ledger(tmp_path / "unknown")] == [(None, None)]


def test_the_machines_cpu_seconds_are_read_from_proc_stat(tmp_path):
    stat = tmp_path / "stat"
    # user nice system idle iowait irq softirq steal guest guest_nice, in clock ticks
    stat.write_text("cpu  1000 200 300 9000 400 60 70 80 90 0\ncpu0 500 100 150 4500 200 30 35 40 45 0\n")
    ticks = os.sysconf("SC_CLK_TCK")
    assert machine_cpu_seconds(stat) == pytest.approx(((1000 + 200 + 300 + 60 + 70) / ticks, 80 / ticks))
    assert machine_cpu_seconds(tmp_path / "missing") is None
    stat.write_text("cpu  1000 200 300 9000 x 60 70 80 90 0\n")  # not a number: no reading, no error
    assert machine_cpu_seconds(stat) is None
    if Path("/proc/stat").exists():
        busy, stolen = machine_cpu_seconds()
        assert busy > 0 and stolen >= 0


def test_a_ledger_with_fields_this_version_does_not_know_still_reads(tmp_path):
    write_ledger(tmp_path, [1.0], [CpuCheckpoint(1.0, 10, 60.0, 61.0, 0.01, 0.5, "c", 1.0, 0.5, 0.0)],
                 ResumePoint(12, 70.0, 71.0, "r", 1.0))
    data = json.loads((tmp_path / "cpu_time.json").read_text())
    data["checkpoints"][0]["a_later_field"] = 3
    data["resume_point"]["a_later_field"] = 4
    (tmp_path / "cpu_time.json").write_text(json.dumps(data))
    (row,) = read_ledger(tmp_path)
    assert row.step == 10 and row.other_cores == 0.5
    assert read_resume_point(tmp_path) == ResumePoint(12, 70.0, 71.0, "r", 1.0)


def _env() -> dict[str, str]:
    env = dict(os.environ, HF_HUB_OFFLINE="1", WANDB_MODE="disabled", OMP_NUM_THREADS="1")
    env.pop("PYTEST_CURRENT_TEST", None)
    return env


def test_lerobot_pad_train_checkpoints_at_a_cpu_mark_through_lerobot_train(toy_dataset_root, tmp_path):
    from test_lerobot_cli import TINY

    from lerobot_pad import PadPolicy
    from lerobot_pad.datasets.toy import TOY_REPO_ID

    out = tmp_path / "run"
    # LeRobot's start-up alone costs more than 0.05 CPU-min: both marks pass at the first check, which
    # saves one checkpoint (the later mark's) and ends the run
    cmd = [str(BIN / "lerobot-pad-train"), "--checkpoint_cpu_minutes=0.02,0.05", *TINY,
           f"--dataset.repo_id={TOY_REPO_ID}", f"--dataset.root={toy_dataset_root}", "--steps=100000",
           f"--output_dir={out}"]
    result = subprocess.run(cmd, env=_env(), capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert result.returncode == 0, result.stderr[-4000:]
    assert "0.05/0.05 CPU-min" in result.stderr  # lerobot-train's bar counts toward the last mark, not --steps
    (row,) = read_ledger(out)
    assert row.mark_minutes == 0.05 and row.cpu_s >= 3.0 and row.step >= 1 and row.update_s > 0
    assert Path(row.checkpoint) == out / "checkpoints" / f"{row.step:06d}"
    assert (out / "checkpoints" / "last").resolve() == Path(row.checkpoint).resolve()
    PadPolicy.from_pretrained(Path(row.checkpoint) / "pretrained_model")


def test_lerobot_pad_train_killed_after_a_resume_point_resumes_from_it(toy_dataset_root, tmp_path):
    from test_lerobot_cli import TINY

    from lerobot_pad.datasets.toy import TOY_REPO_ID

    out = tmp_path / "run"
    # the resume point at 45 CPU-s: the resumed process's own start-up (10-25 CPU-s on a loaded machine, more
    # on LeRobot 0.7) stays well below what it does not train again
    cadence = ["--checkpoint_cpu_minutes=1.0", "--resume_cpu_minutes=0.75"]
    cmd = [str(BIN / "lerobot-pad-train"), *cadence, *TINY, f"--dataset.repo_id={TOY_REPO_ID}",
           f"--dataset.root={toy_dataset_root}", "--steps=100000", f"--output_dir={out}"]
    log = tmp_path / "train.log"
    with log.open("w") as sink:
        child = subprocess.Popen(cmd, env=_env(), stdout=sink, stderr=subprocess.STDOUT, cwd=tmp_path)
    try:
        deadline = time.monotonic() + 600
        while read_resume_point(out) is None:  # the first resume point: then the session ends
            assert child.poll() is None and time.monotonic() < deadline, log.read_text()[-4000:]
            time.sleep(0.2)
        time.sleep(1.0)  # LeRobot moves `last` to it after the save
    finally:
        child.kill()
        child.wait()
    point = read_resume_point(out)
    assert read_ledger(out) == [] and (out / "checkpoints" / "last").resolve().name == f"{point.step:06d}"

    resume = [str(BIN / "lerobot-pad-train"), *cadence,
              f"--config_path={out / 'checkpoints' / 'last' / 'pretrained_model' / 'train_config.json'}",
              "--resume=true"]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    result = subprocess.run(resume, env=_env(), capture_output=True, text=True, timeout=600, cwd=tmp_path)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    assert result.returncode == 0, result.stderr[-4000:]
    own = after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime  # the resumed process's CPU-s
    (row,) = read_ledger(out)
    assert row.mark_minutes == 1.0 and row.step > point.step and row.cpu_s >= 60.0
    assert own < row.cpu_s - 5.0  # its count went on from the resume point's: it trained the rest only
    assert row.cpu_s - point.cpu_s < own - 1.0  # ... and its start-up (imports, dataset, loading) is not counted
    assert (out / "checkpoints" / "last").resolve() == Path(row.checkpoint).resolve()
    assert not (out / "checkpoints" / f"{point.step:06d}").exists()  # a resume point is not kept past the mark
    again = subprocess.run(resume, env=_env(), capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert again.returncode == 0 and "nothing to train" in again.stdout  # every mark is there


# -- jobs --------------------------------------------------------------------------------------------
class FakeProcess:
    def __init__(self, code: int, polls: int = 2) -> None:
        self.code, self.polls = code, polls

    def poll(self):
        self.polls -= 1
        return self.code if self.polls < 0 else None

    def wait(self, timeout=None):
        return self.code

    def send_signal(self, sig):
        pass


def test_jobs_run_one_per_pinned_core_in_order_after_what_they_need(tmp_path, capsys):
    finished: set[str] = {"old"}
    started = []

    def launch(cmd, env, log, cpus):
        started.append((cmd[0], set(cpus), env["OMP_NUM_THREADS"]))
        finished.add(cmd[0]) if cmd[0] != "bad" else None
        return FakeProcess(1 if cmd[0] == "bad" else 0)

    def job(name, after=()):
        return Job(name, [name], tmp_path / f"{name}.log", lambda: name in finished, after=after)

    jobs = [job("old"), job("a"), job("b", after=("a",)), job("bad"), job("c", after=("bad",)), job("d")]
    codes = run_jobs(jobs, cores=[0, 1], launch=launch, sleep=lambda s: None)
    assert "old" not in codes  # already done: not run again
    assert codes == {"a": 0, "bad": 1, "b": 0, "d": 0}  # c is skipped: it needs what failed
    assert [s[0] for s in started[:2]] == ["a", "bad"]  # b waits for a although listed before bad
    assert all(len(cpus) == 1 and cpus <= {0, 1} for _, cpus, _ in started)
    assert {s[2] for s in started} == {"1"}
    assert started[0][1] != started[1][1]  # two at once: one core each
    tallies = [line.split("; ")[1] for line in capsys.readouterr().out.splitlines() if "exit" in line]
    assert tallies[-1] == "4 of 6 jobs done, 0 running"  # bad failed, c never ran
    assert sorted(int(t.split()[0]) for t in tallies) == [2, 2, 3, 4]  # the failed one does not count


def test_a_seeds_trainings_come_before_its_evaluations_and_seeds_stay_in_order(tmp_path):
    layout = Layout(tmp_path, tmp_path / "cfg", BIN, Budget())
    runs = protocol.heldout_runs({"pad": "pad_32", "diffusion": "dp_64", "act": "act_96"})
    seeded = [(run.seed, job) for run in runs for job in (train_job(layout, run), *eval_jobs(layout, run))]
    names = [job.name for job in trainings_first(seeded)]
    assert sorted(names) == sorted(job.name for _, job in seeded)  # every job once
    seed_of = {job.name: seed for seed, job in seeded}
    assert [seed_of[n] for n in names] == sorted(seed_of[n] for n in names)  # seed by seed
    first_seed = [n for n in names if seed_of[n] == 1]
    assert first_seed[:4] == [f"train/{run.name}" for run in runs[:4]]  # all four trainings, in order
    assert all(n.startswith("eval/") for n in first_seed[4:])
    assert first_seed[4:] == [job.name for seed, job in seeded if seed == 1 and job.name.startswith("eval/")]

    finished: set[str] = set()  # two cores: the third training takes the first free core
    started: list[str] = []

    def launch(cmd, env, log, cpus):
        started.append(cmd[0])
        finished.add(cmd[0])
        return FakeProcess(0)

    after = {job.name: job.after for _, job in seeded}
    jobs = [Job(n, [n], tmp_path / "log", lambda n=n: n in finished, after=after[n]) for n in first_seed]
    run_jobs(jobs, cores=[0, 1], launch=launch, sleep=lambda s: None)
    assert started[:4] == first_seed[:4]


def test_a_cut_training_resumes_from_its_last_checkpoint_and_evals_use_the_marks_checkpoint(tmp_path):
    layout = Layout(tmp_path, tmp_path / "cfg", BIN, Budget())
    run = TrainingRun(TUNING, "act", "act_96", 1000)
    job = train_job(layout, run)
    job.prepare(job)
    assert "--resume=true" not in job.cmd and "--policy.type=act" in job.cmd
    out = layout.train_dir(run)
    (out / "checkpoints" / "000040" / "pretrained_model").mkdir(parents=True)
    (out / "checkpoints" / "000040" / "pretrained_model" / "train_config.json").write_text("{}")
    (out / "checkpoints" / "last").symlink_to("000040")
    row = CpuCheckpoint(10.0, 40, 601.0, 700.0, 0.01, 0.5, str(out / "checkpoints" / "000040"), cpu_speed=1.0)
    write_ledger(out, [10, 20], [row])
    assert not job.done()  # the 20-minute mark is missing
    job.prepare(job)
    assert "--resume=true" in job.cmd and job.cmd[-2:] == ["--checkpoint_cpu_minutes=10,20", "--cpu_speed=1"]
    write_ledger(out, [10, 20], [CpuCheckpoint(**{**row.__dict__, "cpu_speed": None})])
    job.prepare(job)  # a checkpoint of a machine whose speed is unknown: the run starts again
    assert "--resume=true" not in job.cmd and not out.exists()
    (out / "checkpoints" / "000040" / "pretrained_model").mkdir(parents=True)
    (out / "checkpoints" / "000040" / "pretrained_model" / "train_config.json").write_text("{}")
    (out / "checkpoints" / "last").symlink_to("000040")
    write_ledger(out, [10, 20], [row])
    job.prepare(job)
    assert job.cmd[1] == f"--config_path={out / 'checkpoints' / '000040' / 'pretrained_model' / 'train_config.json'}"
    (out / "checkpoints" / "last").unlink()  # cut while LeRobot moved `last`: the ledger still names the checkpoint
    job.prepare(job)
    assert "--resume=true" in job.cmd and (out / "checkpoints" / "000040").exists()

    jobs = eval_jobs(layout, run)
    assert len(jobs) == len(TUNING.tasks)  # the sweep evaluates one mark
    first = jobs[0]
    with pytest.raises(BenchmarkError, match="no checkpoint at 20 CPU-min"):
        first.prepare(first)
    row20 = CpuCheckpoint(20.0, 80, 1201.0, 1400.0, 0.01, 0.5, str(out / "checkpoints" / "000080"), cpu_speed=1.0)
    write_ledger(out, [10, 20], [row, row20])
    first.prepare(first)
    assert first.cmd[1] == f"--policy.path={out / 'checkpoints' / '000080' / 'pretrained_model'}"
    assert f"--seed={TUNING.eval_seed}" in first.cmd and f"--env.task={TUNING.tasks[0]}" in first.cmd
    assert f"--eval.n_episodes={Budget().tuning_eval_episodes}" in first.cmd
    assert f"--image_size={Budget().image_size}" in first.cmd  # every policy sees the demos' frames
    log = Path(next(a.split("=", 1)[1] for a in first.cmd if a.startswith("--episode_log=")))
    log.parent.mkdir(parents=True, exist_ok=True)
    (log.parent / "eval_info.json").write_text("{}")
    rows = [{"task": TUNING.tasks[0], "episode": e, "ended": True, "image_size": None, "scene": TUNING.scene}
            for e in range(Budget().tuning_eval_episodes)]
    log.write_text("".join(json.dumps(r) + "\n" for r in rows))
    assert not first.done()  # an evaluation on the env's own frames is redone
    log.write_text("".join(json.dumps({**r, "image_size": Budget().image_size}) + "\n" for r in rows))
    assert first.done()


def test_a_cut_evaluation_goes_on_after_the_episodes_it_finished(tmp_path):
    layout = Layout(tmp_path, tmp_path / "cfg", BIN, Budget())
    run = TrainingRun(HELDOUT, "pad", "pad_32", 1)
    out = layout.train_dir(run)
    row = CpuCheckpoint(10.0, 40, 601.0, 700.0, 0.01, 0.5, str(out / "checkpoints" / "000040"), cpu_speed=1.0)
    write_ledger(out, [10, 20, 40], [row])
    jobs = eval_jobs(layout, run)
    assert [j.name.split("/")[-2] for j in jobs[::len(HELDOUT.tasks)]] == ["cpu40min", "cpu20min", "cpu10min"]
    job = jobs[-len(HELDOUT.tasks)]  # the 10-minute mark, the first task
    seed, n, size, task = HELDOUT.eval_seed, Budget().eval_episodes, protocol.frame_side(run.config, Budget()), HELDOUT.tasks[0]
    job.prepare(job)
    assert f"--seed={seed}" in job.cmd and f"--eval.n_episodes={n}" in job.cmd

    def episode(i: int, number: int, ended: bool = True, scene: str = HELDOUT.scene) -> str:
        return json.dumps({"task": task, "episode": number, "seed": seed + i, "initial_state": [i], "success": True,
                           "steps": 50, "return": 1.0, "image_size": size, "scene": scene, "ended": ended}) + "\n"

    log = layout.eval_dir(run, 10.0, task) / "episodes.jsonl"
    assert f"--scene={HELDOUT.scene}" in job.cmd and HELDOUT.scene == "fast"  # the held-out demos' scene
    log.write_text("".join(episode(i, i, scene="default") for i in range(4)))
    job.prepare(job)  # episodes rendered in another scene than the split's are not kept
    assert f"--seed={seed}" in job.cmd and f"--eval.n_episodes={n}" in job.cmd
    log.write_text("".join(episode(i, i) for i in range(4)) + episode(4, 4, ended=False))
    job.prepare(job)  # the session was cut during episode 4
    assert f"--seed={seed + 4}" in job.cmd and f"--eval.n_episodes={n - 4}" in job.cmd
    assert [r["seed"] for r in read_episodes(log)] == [seed + i for i in range(4)]
    with log.open("a") as f:  # the resumed lerobot-eval numbers its episodes from 0 again
        f.write("".join(episode(i, i - 4) for i in range(4, n)))
    (log.parent / "eval_info.json").write_text("{}")
    assert job.done()
    episodes, _ = gather(layout, [run])
    assert sorted(e["episode"] for e in episodes if e["task"] == task) == list(range(n))  # by their seeds

    redone = CpuCheckpoint(10.0, 41, 602.0, 700.0, 0.01, 0.5, str(out / "checkpoints" / "000041"), cpu_speed=1.0)
    write_ledger(out, [10, 20, 40], [redone])  # the training was redone: its old checkpoint's episodes do not count
    assert not job.done() and gather(layout, [run])[0] == []
    job.prepare(job)
    assert f"--seed={seed}" in job.cmd and f"--eval.n_episodes={n}" in job.cmd and read_episodes(log) == []


def test_a_job_done_since_the_stage_began_is_not_run(tmp_path):
    finished: set[str] = set()

    def launch(cmd, env, log, cpus):
        finished.add(cmd[0])
        finished.add("b")  # another benchmark on the same folder finished b meanwhile
        return FakeProcess(0)

    jobs = [Job(name, [name], tmp_path / f"{name}.log", lambda name=name: name in finished, after=after)
            for name, after in (("a", ()), ("b", ("a",)))]
    assert run_jobs(jobs, cores=[0], launch=launch, sleep=lambda s: None) == {"a": 0}


def test_a_job_that_cannot_start_fails_alone_and_the_rest_run_on(tmp_path, capsys):
    """A BenchmarkError from a job's `prepare` (e.g. a folder it would overwrite) fails that job and skips
    what needs it; the jobs already running are not stopped."""
    finished: set[str] = set()

    def launch(cmd, env, log, cpus):
        finished.add(cmd[0])
        return FakeProcess(0, polls=5)

    def refuse(job):
        raise BenchmarkError("data/x exists already: move it")

    jobs = [Job("long", ["long"], tmp_path / "l.log", lambda: "long" in finished),
            Job("x", ["x"], tmp_path / "x.log", lambda: "x" in finished, prepare=refuse),
            Job("after_x", ["after_x"], tmp_path / "a.log", lambda: "after_x" in finished, after=("x",)),
            Job("other", ["other"], tmp_path / "o.log", lambda: "other" in finished)]
    assert run_jobs(jobs, cores=[0, 1], launch=launch, sleep=lambda s: None) == {"x": 1, "long": 0, "other": 0}
    printed = capsys.readouterr().out
    assert "FAILED: x: data/x exists already: move it" in printed and "skipped: after_x" in printed


def test_a_stage_lists_the_data_its_jobs_need_and_only_that():
    from lerobot_pad_lab.jobs import with_their_data

    def job(name, *after):
        return Job(name, [name], Path(name), lambda: False, after=after)

    data = [job("data/a"), job("data/b"), job("data/mix", "data/a", "data/b"), job("data/unused")]
    listed = with_their_data(data, [job("train/1", "data/mix"), job("eval/1", "train/1")])
    assert [j.name for j in listed] == ["data/a", "data/b", "data/mix", "train/1", "eval/1"]
    assert [j.name for j in with_their_data(data, [job("train/2", "data/b")])] == ["data/b", "train/2"]
    assert with_their_data(data, []) == []  # every run committed already: no demos collected for nothing


# -- evaluation pairing ------------------------------------------------------------------------------
def _evaluate(checkpoint: Path, out: Path, seed: int) -> list[dict]:
    from lerobot_pad.evaluation.episode_log import read_episodes

    log = out / "episodes.jsonl"
    cmd = [sys.executable, str(SHORT_EVAL), f"--policy.path={checkpoint}", "--policy.device=cpu", "--env.type=metaworld",
           "--env.task=plate-slide-v3", "--eval.n_episodes=3", "--eval.batch_size=1", f"--seed={seed}",
           f"--output_dir={out}", "--max_episodes_rendered=0", f"--episode_log={log}", "--paired_episodes=true",
           "--image_size=96"]
    env = dict(_env(), MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"), MAX_STEPS="4")
    result = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=900)
    assert result.returncode == 0, result.stderr[-5000:]
    return read_episodes(log)


def test_two_policies_evaluated_alike_face_identical_initial_states(tmp_path):
    queue = _evaluate(metaworld_checkpoint(tmp_path / "a", n_action_steps=4), tmp_path / "eval_a", seed=500_000)
    controller = _evaluate(metaworld_checkpoint(tmp_path / "b", pose_target="state", executor="pose_controller"),
                           tmp_path / "eval_b", seed=500_000)
    assert [r["episode"] for r in queue] == [0, 1, 2] and all(r["ended"] and r["steps"] == 4 for r in queue)
    assert len(queue[0]["initial_state"]) == 21 and {r["image_size"] for r in queue + controller} == {96}
    # the object and goal are drawn anew for each episode: the log is not one repeated state
    assert len({json.dumps(r["initial_state"]) for r in queue}) == 3
    assert [r["initial_state"] for r in queue] == [r["initial_state"] for r in controller]

    def rows(eps, config):
        return [{"split": "heldout", "config": config, "seed": 1, "mark_minutes": 10.0, "task": r["task"],
                 "episode": r["episode"], "initial_state": json.dumps(r["initial_state"])} for r in eps]

    assert pairing_mismatches(rows(queue, "pad") + rows(controller, "act")) == []
    shifted = [dict(r, episode=(r["episode"] + 1) % 3) for r in rows(controller, "act")]
    assert len(pairing_mismatches(rows(queue, "pad") + shifted)) == 3
    few_demo_rows = [dict(r, split="few_demo") for r in shifted]  # the few-demo runs face the held-out episodes
    assert len(pairing_mismatches(rows(queue, "pad") + few_demo_rows)) == 3


class FakeMetaworldEnv:
    """LeRobot 0.4.4's Meta-World env as far as pairing goes: reset draws the initial state from NumPy's
    global stream (the seed is ignored), and a successful step resets the env itself."""

    def __init__(self, task: str, succeed_at: int | None) -> None:
        self.task, self.succeed_at, self._max_episode_steps = task, succeed_at, 6

    def reset(self, seed=None, **kwargs):
        self.state, self.t = [float(np.random.uniform())], 0
        return self.state, {}

    def step(self, action):
        self.t += 1
        success = self.t == self.succeed_at
        if success:
            self.reset()
        return self.state, 1.0, success, False, {"is_success": success}

    def close(self):
        pass


def _rollouts(env: FakeMetaworldEnv, seed: int, episodes: int) -> None:
    """lerobot-eval's loop: reset with the episode's seed, step until done or the step limit."""
    for episode in range(episodes):
        env.reset(seed=seed + episode)
        for _ in range(env._max_episode_steps):
            if env.step(None)[2]:
                break


@pytest.mark.parametrize("paired", [False, True])
def test_episodes_are_logged_once_and_paired_whatever_the_policy_achieved(tmp_path, monkeypatch, paired):
    from lerobot_pad import compat
    from lerobot_pad.evaluation import episode_log as log_module

    monkeypatch.setattr(compat, "MetaworldEnv", FakeMetaworldEnv, raising=False)
    monkeypatch.setattr(log_module, "initial_state", lambda env: list(env.state))
    logs = {}
    for name, succeed_at in (("succeeds", 3), ("fails", None)):
        np.random.seed(0)  # lerobot-eval seeds the stream once per call
        with contextlib.ExitStack() as stack:
            if paired:
                stack.enter_context(log_module.paired_episodes())
            stack.enter_context(log_module.episode_log(tmp_path / f"{name}.jsonl"))
            _rollouts(FakeMetaworldEnv("reach-v3", succeed_at), seed=100, episodes=3)
        logs[name] = log_module.read_episodes(tmp_path / f"{name}.jsonl")
    # one row per episode the loop ran, the env's own reset after a success not counted as one
    assert [(r["episode"], r["steps"], r["success"], r["ended"]) for r in logs["succeeds"]] == [
        (0, 3, True, True), (1, 3, True, True), (2, 3, True, True)]
    assert [(r["steps"], r["success"]) for r in logs["fails"]] == [(6, False)] * 3
    same = [a["initial_state"] for a in logs["succeeds"]] == [b["initial_state"] for b in logs["fails"]]
    assert same is paired  # unpaired, the success's extra draw shifts every later episode


# -- the tables --------------------------------------------------------------------------------------
def _episode(split, config, seed, mark, task, episode, success):
    method = "pad" if config.startswith(protocol.POSE_ONLY) else next(
        m for m, c in protocol.sweeps(Budget()).items() if config in c)
    return {"split": split, "method": method,
            "config": config, "seed": seed, "mark_minutes": mark, "step": 100, "cpu_s": 60.0 * mark, "task": task,
            "episode": episode, "success": success, "steps": 50, "return": 1.0, "initial_state": f"[{episode}]",
            "image_size": protocol.frame_side(config, Budget()), "scene": protocol.SPLITS[split].scene}


def test_the_sweep_winner_is_the_best_at_the_last_tuning_mark_and_tables_show_mean_and_range(tmp_path):
    budget = Budget()
    rows = []
    rates = {"pad_32": 0.2, "pad_lr3e-4_32": 0.4, "pad_actions8_32": 0.6, "dp_48": 0.6}
    for configs in protocol.sweeps(budget).values():
        for config in configs:
            for mark in budget.tuning_cpu_minutes:  # only the evaluated mark counts
                for task in TUNING.tasks:
                    rate = rates.get(config, 0.4) if mark == budget.tuning_eval_minutes else 1.0 - rates.get(config, 0.4)
                    n = budget.tuning_eval_episodes
                    rows += [_episode("tuning", config, seed, mark, task, e, int(e < n * rate))
                             for seed in TUNING.train_seeds for e in range(n)]
    chosen = winners(rows, budget, TUNING.tasks)
    assert chosen["pad"]["config"] == "pad_actions8_32" and chosen["diffusion"]["config"] == "dp_48"
    assert chosen["act"]["config"] == "act_96"  # a tie: the first in the sweep's order
    assert winners(rows[:-1][:10], budget, TUNING.tasks) == {}  # incomplete: no winner
    # a configuration evaluated with one tuning seed only does not choose: its method has no winner yet
    one_seed = [r for r in rows if not (r["config"] == "pad_small_32" and r["seed"] == TUNING.train_seeds[1])]
    assert "pad" not in winners(one_seed, budget, TUNING.tasks) and "act" in winners(one_seed, budget, TUNING.tasks)
    # the mean over both seeds decides: pad_small_32 best with one seed, beaten over the two
    boosted = [dict(r, success=1) if r["config"] == "pad_small_32" and r["seed"] == TUNING.train_seeds[0] else
               dict(r, success=0) if r["config"] == "pad_small_32" else r for r in rows]
    assert winners(boosted, budget, TUNING.tasks)["pad"]["config"] == "pad_actions8_32"  # 0.5 against 0.6

    held = [_episode("heldout", "pad_32", seed, 10.0, task, e, int(e < seed * 2)) for seed in (1, 2, 3)
            for task in HELDOUT.tasks for e in range(10)]
    table = heldout_markdown(held, {"pad": "pad_32"}, [10.0], HELDOUT.tasks)
    assert "| pad | pad_32 | 10 | 3 | 40% (20-60) |" in table
    partial = held + [_episode("heldout", "pad_32", 4, 10.0, HELDOUT.tasks[0], e, 1) for e in range(10)]
    assert heldout_markdown(partial, {"pad": "pad_32"}, [10.0], HELDOUT.tasks) == table  # seed 4 lacks 3 tasks
    assert "| pad |" not in heldout_markdown(held[:10], {"pad": "pad_32"}, [10.0], HELDOUT.tasks)  # no seed complete
    written = write_results(tmp_path, rows + held, [], budget, TUNING.tasks, HELDOUT.tasks)
    assert {p.name for p in written} >= {"episodes.csv", "training.csv", "winners.json", "results.md"}
    assert "Paired: every evaluated episode" in (tmp_path / "results.md").read_text()
    # one run facing another initial state on an episode the others faced: the table says so
    moved = [dict(r, initial_state="[99]") if r["seed"] == 3 and r["episode"] == 0 else r for r in held]
    write_results(tmp_path, rows + moved, [], budget, TUNING.tasks, HELDOUT.tasks)
    assert "NOT paired" in (tmp_path / "results.md").read_text()
    write_results(tmp_path, rows + held, [], budget, TUNING.tasks, HELDOUT.tasks)
    # the winners' paired difference on the held-out episodes: PAD's winner at 40% against a DP that solves none
    held_pad = [dict(r, config="pad_actions8_32") for r in held]
    held_dp = [_episode("heldout", "dp_48", seed, 10.0, task, e, 0) for seed in (1, 2, 3) for task in HELDOUT.tasks
               for e in range(10)]
    # a fourth seed evaluated on the env's own frames does not count, and ACT lacks a task: no difference
    on_env_frames = [dict(_episode("heldout", "dp_48", 4, 10.0, task, e, 1), image_size=None)
                     for task in HELDOUT.tasks for e in range(10)]
    act = [_episode("heldout", "act_96", 1, 10.0, task, e, 1) for task in HELDOUT.tasks[:3] for e in range(10)]
    write_results(tmp_path / "diff", rows + held_pad + held_dp + on_env_frames + act, [], budget, TUNING.tasks,
                  HELDOUT.tasks)
    text = (tmp_path / "diff" / "results.md").read_text()
    assert "| pad_actions8_32 | dp_48 | 10 | 3 / 3 | 40 | +40.0 |" in text and "| pad_actions8_32 | act_96 |" not in text


def test_training_csv_has_the_load_columns_once_a_checkpoint_measured_them(tmp_path):
    from lerobot_pad_lab.results import read_csv

    row = {"split": "tuning", "method": "pad", "config": "pad_32", "seed": 1000, "mark_minutes": 10.0, "step": 10,
           "cpu_s": 600.0, "cpu_speed": 1.0, "wall_s": 700.0, "data_s": 0.1, "update_s": 1.0}
    unmeasured = dict(row, other_cores=None, stolen_cores=None)  # as gather gives a ledger without them
    write_results(tmp_path / "old", [], [unmeasured], Budget(), TUNING.tasks, HELDOUT.tasks)
    # what code before the load columns and machine ids writes, and can read and rewrite
    assert (tmp_path / "old" / "training.csv").read_text().splitlines()[0] == (
        "split,method,config,seed,mark_minutes,step,cpu_s,cpu_speed,wall_s,data_s,update_s")
    write_results(tmp_path / "new", [], [dict(row, other_cores=0.5, stolen_cores=0.06), dict(unmeasured, seed=1)],
                  Budget(), TUNING.tasks, HELDOUT.tasks)
    rows = read_csv(tmp_path / "new" / "training.csv")
    assert [(r["other_cores"], r["stolen_cores"]) for r in rows] == [(0.5, 0.06), (None, None)]
    table = (tmp_path / "new" / "results.md").read_text()
    assert "| 2 | 10 | 0.017 | 11.7 | 0.100 | 1.000 | 0.50 (1 of 2 runs) | 0.06 (1 of 2 runs) |" in table
    write_results(tmp_path / "all", [], [dict(row, other_cores=0.5, stolen_cores=0.06)], Budget(), TUNING.tasks,
                  HELDOUT.tasks)
    assert "| 1 | 10 | 0.017 | 11.7 | 0.100 | 1.000 | 0.50 | 0.06 |" in (tmp_path / "all" / "results.md").read_text()


def test_runs_complete_in_the_committed_rows_are_kept_and_not_run_again(tmp_path):
    """A new machine has none of the benchmark's folders: the rows committed in the results folder say which
    runs are done (kept as they are, not trained again); an incomplete committed run is redone."""
    from lerobot_pad_lab.results import gather, is_complete, read_results

    budget = Budget()
    layout = Layout(tmp_path / "out", tmp_path / "cfg", BIN, budget)
    done, cut = TrainingRun(TUNING, "pad", "pad_32", 1000), TrainingRun(TUNING, "act", "act_96", 1000)

    def checkpoint_rows(config, marks):
        method = "pad" if config == "pad_32" else "act"
        return [{"split": "tuning", "method": method, "config": config, "seed": 1000, "mark_minutes": m, "step": 10,
                 "cpu_s": 60.0 * m, "cpu_speed": 1.0, "wall_s": 70.0 * m, "data_s": 0.1, "update_s": 1.0}
                for m in marks]

    episodes = [_episode("tuning", "pad_32", 1000, budget.tuning_eval_minutes, t, e, 1) for t in TUNING.tasks
                for e in range(budget.tuning_eval_episodes)]
    training = checkpoint_rows("pad_32", budget.tuning_cpu_minutes) + checkpoint_rows("act_96", [10.0])
    write_results(tmp_path / "results", episodes, training, budget, TUNING.tasks, HELDOUT.tasks)
    committed = read_results(tmp_path / "results")
    assert is_complete(layout, done, *committed)
    assert not is_complete(layout, cut, *committed)  # trained to 10 of 20 CPU-minutes, never evaluated
    assert not is_complete(layout, done, committed[0][:-1], committed[1])  # one episode short
    env_frames = [dict(r, image_size=None) for r in committed[0]]
    assert not is_complete(layout, done, env_frames, committed[1])  # evaluated on the env's 480x480 frames
    unmeasured = [dict(r, cpu_speed=None) for r in committed[1]]
    assert not is_complete(layout, done, committed[0], unmeasured)  # a machine whose speed is unknown

    rows, ledger = gather(layout, [done, cut], committed)
    assert len(rows) == len(episodes) and {r["config"] for r in ledger} == {"pad_32"}  # act is being redone
    out = layout.train_dir(cut)  # ... and its new run's checkpoint takes the place of the committed one
    write_ledger(out, [10, 20], [CpuCheckpoint(10.0, 44, 600.5, 650.0, 0.01, 0.5, str(out / "checkpoints" / "x"),
                                               cpu_speed=1.0)])
    _, ledger = gather(layout, [done, cut], committed)
    assert [r["step"] for r in ledger if r["config"] == "act_96"] == [44]
    write_ledger(out, [10, 20], [CpuCheckpoint(10.0, 44, 600.5, 650.0, 0.01, 0.5, str(out / "checkpoints" / "x"))])
    assert not [r for r in gather(layout, [done, cut], committed)[1] if r["config"] == "act_96"]  # unmeasured

    from lerobot_pad_lab.cli import comparison as cli

    started = []
    monkey = pytest.MonkeyPatch()
    monkey.setattr(cli, "run_jobs", lambda jobs, cores, **kw: started.extend(j.name for j in jobs) or {})
    with monkey.context():
        cli.main(["--stages", "tune", "--output_dir", str(tmp_path / "out"), "--results_dir",
                  str(tmp_path / "results"), "--bin_dir", str(BIN)])
    monkey.undo()
    assert not any(name.startswith(f"train/{done.name}") or name.startswith(f"eval/{done.name}") for name in started)
    assert f"train/{cut.name}" in started
    assert len(read_results(tmp_path / "results")[0]) == len(episodes)  # the committed rows survived the rewrite


def test_the_seeds_flag_runs_only_the_training_seeds_it_names(tmp_path, monkeypatch):
    """--seeds keeps the held-out and few-demo stages to the named training seeds (so a session can run one
    seed and end), and names the problem when a seed is not one of the protocol's."""
    from lerobot_pad_lab.cli import comparison as cli

    started: list[str] = []
    monkeypatch.setattr(cli, "run_jobs", lambda jobs, cores, **kw: started.extend(j.name for j in jobs) or {})
    args = ["--stages", "heldout,fewdemo", "--output_dir", str(tmp_path / "out"), "--results_dir",
            str(tmp_path / "results"), "--bin_dir", str(BIN), "--cpu_speed", "1.0",
            "--winners", "pad=pad_32,diffusion=dp_64,act=act_96"]

    def seeds_started() -> dict[str, set[str]]:
        found: dict[str, set[str]] = {}
        for name in started:
            kind, split, *rest = name.split("/")
            if kind in ("train", "eval"):
                found.setdefault(split, set()).update(part for part in rest if part.startswith("seed"))
        return found

    assert cli.main(args + ["--seeds", "2"]) == 0
    assert seeds_started() == {"heldout": {"seed2"}, "few_demo": {"seed2"}}
    started.clear()
    assert cli.main(args) == 0
    assert seeds_started() == {"heldout": {f"seed{s}" for s in range(1, 6)}, "few_demo": {"seed1", "seed2", "seed3"}}
    for bad in ("6", "two", ","):
        with pytest.raises(SystemExit):
            cli.main(args + ["--seeds", bad])


def test_a_seeds_runs_are_compared_on_one_machine(tmp_path):
    """A held-out seed whose methods ran on two machines is trained again on one: its runs complete on
    another machine are redone beside the runs still to do, and the tables leave such a seed out."""
    from lerobot_pad_lab.results import read_results, redone_on_this_machine, seeds_across_machines

    budget = Budget()
    layout = Layout(tmp_path / "out", tmp_path / "cfg", BIN, budget)
    winning = {"pad": "pad_32", "diffusion": "dp_64", "act": "act_96"}
    runs = {(r.method, r.seed): r for r in protocol.heldout_runs(winning) if r.config in winning.values()}

    def complete(method, seed, speed):
        config = winning[method]
        training = [{"split": "heldout", "method": method, "config": config, "seed": seed, "mark_minutes": m,
                     "step": 10, "cpu_s": 60.0 * m, "cpu_speed": speed, "wall_s": 70.0 * m, "data_s": 0.1,
                     "update_s": 1.0} for m in budget.cpu_minutes]
        episodes = [dict(_episode("heldout", config, seed, m, t, e, int(method == "pad")), cpu_speed=speed)
                    for m in budget.cpu_minutes for t in HELDOUT.tasks for e in range(budget.eval_episodes)]
        return episodes, training

    def committed_of(*done):
        episodes, training = [], []
        for method, seed, speed in done:
            e, t = complete(method, seed, speed)
            episodes, training = episodes + e, training + t
        write_results(tmp_path / "results", episodes, training, budget, TUNING.tasks, HELDOUT.tasks, winning)
        return read_results(tmp_path / "results")

    # seed 1: PAD done on machine A, the rest to do on machine B: PAD is trained again on B
    committed = committed_of(("pad", 1, 1.058))
    assert redone_on_this_machine(layout, runs.values(), committed, 0.891) == {runs["pad", 1].name}
    assert redone_on_this_machine(layout, runs.values(), committed, 1.058) == set()  # back on machine A
    # every method of seed 1 on one machine: nothing is redone, whichever machine this is
    committed = committed_of(*((m, 1, 0.891) for m in METHODS))
    assert redone_on_this_machine(layout, runs.values(), committed, 1.2) == set()
    # seed 2 done on two machines: the runs of the other machine are redone
    committed = committed_of(("pad", 2, 1.058), ("diffusion", 2, 0.891), ("act", 2, 0.891))
    assert redone_on_this_machine(layout, runs.values(), committed, 0.891) == {runs["pad", 2].name}

    def heldout_table() -> str:
        text = (tmp_path / "results" / "results.md").read_text()
        return text[text.index("## Held-out"):text.index("## Training")]

    text = (tmp_path / "results" / "results.md").read_text()
    assert seeds_across_machines(committed[1], "heldout") == {2: [(0.891, None), (1.058, None)]}
    assert ("Left out of the tables below, trained on more than one machine: heldout seed 2 (machines by CPU "
            "speed and id: 0.891, 1.058)") in text
    assert "| pad |" not in heldout_table()  # seed 2 was the only seed: no comparison row
    committed = committed_of(*((m, 1, 0.891) for m in METHODS), ("pad", 2, 1.058), ("diffusion", 2, 0.891))
    assert "| pad | pad_32 | 40 | 1 | 100% | 100% | 100% | 100% | 100% |" in heldout_table()  # seed 1 alone
    assert "| diffusion | dp_64 | 40 | 1 | 0% |" in heldout_table()


def test_two_machines_of_one_cpu_speed_are_told_apart_by_their_ids(tmp_path, monkeypatch):
    """A seed's runs made on two machines that measured the same CPU speed are redone and left out of the
    tables, once training rows carry machine ids; rows from before ids match a machine by speed, and get
    its id where its ledgers hold their checkpoints."""
    from lerobot_pad_lab import cpu_speed
    from lerobot_pad_lab.cli import comparison as cli
    from lerobot_pad_lab.cpu_time import CpuCheckpoint, write_ledger
    from lerobot_pad_lab.results import (
        read_results,
        redone_on_this_machine,
        seeds_across_machines,
        stamp_trained_here,
    )

    # the id is made once, kept in machine.json beside the measured speed, and survives a new measurement
    assert cli.machine_id(tmp_path / "none", create=False) is None and not (tmp_path / "none").exists()
    newer = {"cpu_speed": 0.9, "seconds": 1.2, "cpu": cpu_speed.cpu_name(),
             "workload_version": cpu_speed.WORKLOAD_VERSION + 1}  # a new workload: measured again
    monkeypatch.setattr(cpu_speed, "measure_speed", lambda: dict(newer))
    first = cli.machine_id(tmp_path / "a")
    assert cli.machine_speed(tmp_path / "a", None) == 0.9 and cli.machine_id(tmp_path / "a") == first
    assert cli.machine_id(tmp_path / "b") != first  # a fresh machine's empty folder: another id

    budget = Budget()
    layout = Layout(tmp_path / "out", tmp_path / "cfg", BIN, budget)
    winning = {"pad": "pad_32", "diffusion": "dp_64", "act": "act_96"}
    runs = {(r.method, r.seed): r for r in protocol.heldout_runs(winning) if r.config in winning.values()}

    def rows_of(method, machine):
        config = winning[method]
        training = [{"split": "heldout", "method": method, "config": config, "seed": 1, "mark_minutes": m,
                     "step": 10 * int(m), "cpu_s": 60.0 * m, "cpu_speed": 0.914, "machine": machine, "wall_s": 70.0 * m,
                     "data_s": 0.1, "update_s": 1.0} for m in budget.cpu_minutes]
        episodes = [dict(_episode("heldout", config, 1, m, t, e, 1), cpu_speed=0.914)
                    for m in budget.cpu_minutes for t in HELDOUT.tasks for e in range(budget.eval_episodes)]
        return episodes, training

    def committed_of(*done):
        episodes, training = [], []
        for method, machine in done:
            e, t = rows_of(method, machine)
            episodes, training = episodes + e, training + t
        write_results(tmp_path / "results", episodes, training, budget, TUNING.tasks, HELDOUT.tasks, winning)
        return read_results(tmp_path / "results")

    # PAD and the diffusion policy done on machine A, ACT to do on machine B of the same speed: both are redone
    committed = committed_of(("pad", "aaaa"), ("diffusion", "aaaa"))
    redo = {runs["pad", 1].name, runs["diffusion", 1].name}
    assert redone_on_this_machine(layout, runs.values(), committed, 0.914, "bbbb") == redo
    assert redone_on_this_machine(layout, runs.values(), committed, 0.914, "aaaa") == set()  # back on A
    committed = committed_of(("pad", "aaaa"), ("diffusion", "aaaa"), ("act", "bbbb"))
    assert redone_on_this_machine(layout, runs.values(), committed, 0.914, "aaaa") == {runs["act", 1].name}
    assert seeds_across_machines(committed[1], "heldout") == {1: [(0.914, "aaaa"), (0.914, "bbbb")]}
    text = (tmp_path / "results" / "results.md").read_text()
    assert "heldout seed 1 (machines by CPU speed and id: 0.914 #aaaa, 0.914 #bbbb)" in text

    # rows from before ids: without an id here, one machine by speed, as before; with one, another machine's,
    # but for the runs whose checkpoints this machine's ledgers hold
    committed = committed_of(("pad", ""), ("diffusion", ""))
    assert redone_on_this_machine(layout, runs.values(), committed, 0.914) == set()
    assert redone_on_this_machine(layout, runs.values(), committed, 0.914, "bbbb") == redo
    pad = runs["pad", 1]
    write_ledger(layout.train_dir(pad), budget.cpu_minutes, [
        CpuCheckpoint(mark_minutes=m, step=10 * int(m), cpu_s=60.0 * m, wall_s=70.0 * m, data_s=0.1, update_s=1.0,
                      checkpoint=str(layout.train_dir(pad) / f"{m}"), cpu_speed=0.914) for m in budget.cpu_minutes])
    stamped = stamp_trained_here(layout, committed[1], "bbbb")
    assert {r["method"]: r.get("machine") for r in stamped} == {"pad": "bbbb", "diffusion": None}
    assert len(stamped) == len(committed[1]) and not any(r.get("machine") for r in committed[1])  # a copy
    here = (committed[0], stamped, committed[2])
    assert redone_on_this_machine(layout, runs.values(), here, 0.914, "bbbb") == {runs["diffusion", 1].name}
    # a ledger that holds only some of a run's committed checkpoints: not this machine's run
    write_ledger(layout.train_dir(pad), budget.cpu_minutes, [
        CpuCheckpoint(mark_minutes=10.0, step=100, cpu_s=600.0, wall_s=700.0, data_s=0.1, update_s=1.0,
                      checkpoint=str(layout.train_dir(pad) / "10"), cpu_speed=0.914)])
    assert not any(r.get("machine") for r in stamp_trained_here(layout, committed[1], "bbbb"))


def test_the_benchmark_names_the_rows_it_gathers_by_this_machines_id(tmp_path):
    """lerobot-pad-benchmark gives the training rows of this machine's ledgers, and the committed rows of
    the runs they hold, the id in machine.json; training.csv has no machine column before any row has an id."""
    from lerobot_pad_lab import cpu_speed
    from lerobot_pad_lab.cli import comparison as cli
    from lerobot_pad_lab.cpu_time import CpuCheckpoint, write_ledger
    from lerobot_pad_lab.results import read_csv

    budget = Budget()
    out, results = tmp_path / "out", tmp_path / "results"
    layout = Layout(out, tmp_path / "cfg", BIN, budget)
    committed_run, local_run = protocol.tuning_runs(budget)[:2]
    for run in (committed_run, local_run):
        write_ledger(layout.train_dir(run), layout.marks(run), [
            CpuCheckpoint(mark_minutes=m, step=int(m), cpu_s=60.0 * m, wall_s=70.0 * m, data_s=0.1, update_s=1.0,
                          checkpoint=str(layout.train_dir(run) / f"{m:g}"), cpu_speed=0.914)
            for m in layout.marks(run)])
    args = ["--stages", "table", "--output_dir", str(out), "--results_dir", str(results), "--bin_dir", str(BIN)]
    assert cli.main(args) == 0  # no machine.json: nothing trained here under the benchmark, no id made
    assert not (out / "machine.json").exists() and "machine" not in (results / "training.csv").read_text()
    # committed complete (episodes of every task at every mark), as an earlier commit of this machine wrote it
    episodes = [_episode("tuning", committed_run.config, committed_run.seed, m, t, e, 1)
                for m in layout.eval_marks(committed_run) for t in TUNING.tasks
                for e in range(budget.tuning_eval_episodes)]
    write_results(results, episodes, read_csv(results / "training.csv"), budget, TUNING.tasks, HELDOUT.tasks)
    (out / "machine.json").write_text(json.dumps({"cpu_speed": 0.914, "cpu": cpu_speed.cpu_name(),
                                                  "workload_version": cpu_speed.WORKLOAD_VERSION}))
    assert cli.main(args) == 0
    name = json.loads((out / "machine.json").read_text())["machine_id"]
    rows = read_csv(results / "training.csv")
    assert {(r["config"], r["seed"]) for r in rows} == {(r.config, r.seed) for r in (committed_run, local_run)}
    assert {r["machine"] for r in rows} == {name}
    assert len(read_csv(results / "episodes.csv")) == len(episodes)  # the committed run was kept as complete


def test_the_held_out_split_is_recorded_and_evaluated_in_its_own_scene(tmp_path):
    """The held-out and the tuning demos and evaluations render the fast scene (the winners are chosen on the
    frames they are reported on); the env's own scene is asked for by no flag; an episode evaluated in
    another scene than its split's does not count."""
    from lerobot_pad_lab import few_demo
    from lerobot_pad_lab.jobs import collect_job
    from lerobot_pad_lab.results import is_complete

    layout = Layout(tmp_path, tmp_path / "cfg", BIN, Budget())
    held, tuning = collect_job(layout, HELDOUT).cmd, collect_job(layout, TUNING).cmd
    assert held[held.index("--scene") + 1] == HELDOUT.scene == "fast" == tuning[tuning.index("--scene") + 1]
    default = collect_job(layout, TUNING, "env_scene", scene="default").cmd
    assert "--scene" not in default
    video = collect_job(layout, TUNING, few_demo.TUNING_VIDEO, scene=few_demo.FEW_DEMO.scene).cmd
    assert video[video.index("--scene") + 1] == "fast" and few_demo.FEW_DEMO.scene == "fast"
    run = TrainingRun(HELDOUT, "pad", "pad_32", 1)
    # runs of the fast scene have folders of their own, so a default-scene checkpoint is never taken for one
    assert layout.train_dir(run) == tmp_path / "train" / "fast_scene" / run.name
    assert layout.eval_dir(run, 10.0, "x").is_relative_to(tmp_path / "eval" / "fast_scene")
    tuning_run = TrainingRun(TUNING, "pad", "pad_32", 1000)
    assert layout.train_dir(tuning_run) == tmp_path / "train" / "fast_scene" / tuning_run.name  # the same rule
    info = tmp_path / "data" / "heldout" / "meta" / "info.json"  # the default scene's demos: not done
    info.parent.mkdir(parents=True)
    info.write_text(json.dumps({"total_episodes": 80}))
    job = collect_job(layout, HELDOUT)
    assert not job.done()
    job.prepare(job)  # before collecting: the other scene's demos are kept aside, not mixed with the new ones
    assert not info.exists() and (tmp_path / "data" / "heldout.default_scene" / "meta" / "info.json").exists()
    info.parent.mkdir(parents=True)
    info.write_text(json.dumps({"total_episodes": 80}))
    with pytest.raises(BenchmarkError, match="heldout.default_scene exists already"):
        job.prepare(job)  # nothing is overwritten
    (info.parent / "metaworld_scene.json").write_text(json.dumps({"scene": "fast"}))
    assert collect_job(layout, HELDOUT).done()
    job.prepare(job)  # this scene's demos stay where they are
    assert info.exists()
    training = [{"split": "heldout", "method": "pad", "config": "pad_32", "seed": 1, "mark_minutes": m, "step": 10,
                 "cpu_s": 60.0 * m, "cpu_speed": 1.0, "wall_s": 70.0 * m, "data_s": 0.1, "update_s": 1.0}
                for m in Budget().cpu_minutes]
    episodes = [_episode("heldout", "pad_32", 1, m, t, e, 1) for m in Budget().cpu_minutes for t in HELDOUT.tasks
                for e in range(Budget().eval_episodes)]
    assert is_complete(layout, run, episodes, training)
    assert not is_complete(layout, run, [dict(r, scene="default") for r in episodes], training)
    assert not is_complete(layout, run, [{k: v for k, v in r.items() if k != "scene"} for r in episodes], training)
    winning = {"pad": "pad_32", "diffusion": "dp_64", "act": "act_96"}
    for rows, shown in ((episodes, True), ([dict(r, scene="default") for r in episodes], False)):
        write_results(tmp_path / "results", rows, training, Budget(), TUNING.tasks, HELDOUT.tasks, winning)
        text = (tmp_path / "results" / "results.md").read_text()
        assert ("| pad | pad_32 | 40 | 1 | 100% |" in text[text.index("## Held-out"):]) == shown  # its scene only
        assert (tmp_path / "results" / "curve.png").exists() == shown


def test_the_held_out_tables_carry_the_pose_only_ablation_and_state_only_significant_differences(tmp_path):
    winning = {"pad": "pad_32", "diffusion": "dp_48", "act": "act_32"}
    rate = {"pad_32": 0.9, "pad_pose_only_32": 0.1, "dp_48": 0.1, "act_32": 0.9}  # PAD level with ACT
    rows = []
    for config, r in rate.items():
        for seed in HELDOUT.train_seeds:
            hits = round(10 * (r + (0.1 if config == "act_32" and seed % 2 else 0)))  # ACT's seeds differ a little
            rows += [_episode("heldout", config, seed, 40.0, task, e, int(e < min(hits, 10)))
                     for task in HELDOUT.tasks for e in range(10)]
    write_results(tmp_path, rows, [], Budget(), TUNING.tasks, HELDOUT.tasks, winning)
    text = (tmp_path / "results.md").read_text()
    assert "| pad | pad_pose_only_32 | 40 | 5 |" in text  # the ablation's row, five seeds
    claims = text[text.index("Differences that hold at p < 0.05"):].split("\n")[0]
    assert "pad_32 over pad_pose_only_32 by 80.0 points at 40 CPU-min (p = 0.008, 5 and 5 seeds)" in claims
    assert "pad_32 over dp_48" in claims and "act_32 over pad_pose_only_32" in claims
    assert "pad_32 over act_32" not in claims and "act_32 over pad_32" not in claims  # not established


def test_the_sweep_evaluates_each_run_right_after_its_training(tmp_path, monkeypatch):
    """A sweep run's rows are complete (and carried to the next machine) once it is evaluated: its
    evaluations follow its training in the job list, before the next run's training; the held-out stage
    keeps a seed's trainings first."""
    from lerobot_pad_lab.cli import comparison as cli

    started: list[str] = []
    monkeypatch.setattr(cli, "run_jobs", lambda jobs, cores, **kw: started.extend(j.name for j in jobs) or {})
    args = ["--output_dir", str(tmp_path / "out"), "--results_dir", str(tmp_path / "results"), "--bin_dir", str(BIN),
            "--cpu_speed", "1.0"]
    assert cli.main(["--stages", "tune", *args]) == 0
    jobs = [n for n in started if not n.startswith("data/")]
    first = protocol.tuning_runs(Budget())[0]
    evals = [f"eval/{first.name}/cpu20min/{task}" for task in TUNING.tasks]
    assert jobs[:4] == [f"train/{first.name}", *evals]
    started.clear()
    assert cli.main(["--stages", "heldout", *args, "--winners", "pad=pad_32,diffusion=dp_48,act=act_32"]) == 0
    jobs = [n for n in started if not n.startswith("data/")]
    assert all(n.startswith("train/") for n in jobs[:4]) and jobs[4].startswith("eval/")
