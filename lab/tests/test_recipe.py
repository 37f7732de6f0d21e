"""lerobot-pad-recipe: the command lines of each stage, training all runs at once for the same wall clock,
the checkpoint each reached at the deadline, the evaluation bound, --extra_run and recipe.json. Fake
children stand in for lerobot-train and the eval tools (a fake clock: no real training, seconds)."""

from __future__ import annotations

import json
import os
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import pytest

from lerobot_pad.cli import evaluate_dataset
from lerobot_pad_lab.cli.recipe import parse_args
from lerobot_pad_lab.recipe import CONFIGS_DIR, Recipe, Run, Settings, last_logged_step, merge_args

TASKS = "button-press-topdown-v3,drawer-close-v3"


class FakeClock:
    """Time passes only in `sleep`, and then every live fake child makes progress (`tick`)."""

    def __init__(self) -> None:
        self.now = 0.0
        self.children: list[FakeChild] = []

    def __call__(self) -> float:
        return self.now

    def sleep(self, seconds: float) -> None:
        self.now += seconds
        for child in self.children:
            if child.code is None:
                child.tick()


def _flag(cmd: list[str], key: str) -> str:
    """The value of `--key=v` or `--key v` in a command."""
    for i, token in enumerate(cmd):
        if token.startswith(key + "="):
            return token.split("=", 1)[1]
        if token == key:
            return cmd[i + 1]
    raise KeyError(key)


class FakeChild:
    """A child process; `tick()` as time passes, done when `code` is set."""

    def __init__(self, launcher: FakeLauncher, cmd: list[str], env: dict, log: Path | None) -> None:
        self.launcher, self.cmd, self.env, self.log = launcher, cmd, env, log
        self.program = Path(cmd[0]).name
        self.signals: list[tuple[int, float]] = []
        self.code: int | None = None
        self.started = launcher.clock()

    def tick(self) -> None:  # subclasses: progress
        pass

    def poll(self) -> int | None:
        return self.code

    def wait(self, timeout: float | None = None) -> int:
        if self.code is None:
            raise subprocess.TimeoutExpired(self.cmd, timeout)
        return self.code

    def send_signal(self, sig: int) -> None:
        self.signals.append((sig, self.launcher.clock()))
        if sig == signal.SIGKILL:
            self.code = -9


class FakeTrain(FakeChild):
    """lerobot-train at `rate` steps per (fake) second: logs, checkpoints every --save_freq, `last` link."""

    def __init__(self, *args, rate: float, ignore_sigint: bool = False) -> None:
        super().__init__(*args)
        self.rate, self.ignore_sigint = rate, ignore_sigint
        self.out, self.freq = Path(_flag(self.cmd, "--output_dir")), int(_flag(self.cmd, "--save_freq"))
        self.saved = 0

    def save(self, step: int) -> None:
        model = self.out / "checkpoints" / f"{step:06d}" / "pretrained_model"
        model.mkdir(parents=True)
        (model / "config.json").write_text("{}")
        last = self.out / "checkpoints" / "last"
        last.unlink(missing_ok=True)
        last.symlink_to(f"{step:06d}")
        self.saved = step

    def tick(self) -> None:
        step = int((self.launcher.clock() - self.started) * self.rate)
        self.log.write_text(f"INFO step:{step} smpl:{32 * step} loss:0.1\n")
        while self.saved + self.freq <= step:
            self.save(self.saved + self.freq)

    def send_signal(self, sig: int) -> None:
        super().send_signal(sig)
        if sig == signal.SIGINT and not self.ignore_sigint:
            self.save(self.saved + self.freq)  # a save finishing during the shutdown: must not be evaluated
            self.code = 1


class FakeEval(FakeChild):
    """eval-suite run: busy for 3 ticks, then writes eval_info.json (diffusion succeeds less)."""

    def __init__(self, *args) -> None:
        super().__init__(*args)
        self.polls = 3

    def tick(self) -> None:
        self.polls -= 1
        if self.polls > 0:
            return
        out = Path(_flag(self.cmd, "--output_dir"))
        out.mkdir(parents=True)
        ok = 0.0 if _flag(self.cmd, "--name") == "diffusion" else 1.0
        n = int(_flag(self.cmd, "--eval.n_episodes"))
        per_task = [{"task_group": t, "task_id": 0, "metrics": {"successes": [ok] * n}}
                    for t in _flag(self.cmd, "--tasks").split(",")]
        (out / "eval_info.json").write_text(json.dumps({"per_task": per_task}))
        self.code = 0


class FakeDone(FakeChild):
    """collect, evaluate-dataset, table: write what they would and end at once."""

    def __init__(self, *args) -> None:
        super().__init__(*args)
        self.tick()

    def tick(self) -> None:
        if self.program == "lerobot-pad-evaluate-dataset":
            Path(_flag(self.cmd, "--json")).write_text('{"pose_mae": 0.1}')
            self.log.write_text("pose MAE 0.1\n")
        elif self.program == "lerobot-pad-eval-suite":
            (Path(_flag(self.cmd, "--output_dir")) / "success.md").write_text("| task |\n")
        self.code = 0


class FakeLauncher:
    def __init__(self, clock: FakeClock, rates: dict[str, float] | None = None, ignore_sigint=()) -> None:
        self.clock, self.rates, self.ignore_sigint = clock, rates or {}, set(ignore_sigint)
        self.children: list[FakeChild] = []
        self.max_live_evals = 0

    def __call__(self, cmd: list[str], env: dict, log: Path | None) -> FakeChild:
        program = Path(cmd[0]).name
        if program == "lerobot-train":
            name = Path(_flag(cmd, "--output_dir")).name
            child = FakeTrain(self, cmd, dict(env), log, rate=self.rates.get(name, 1.0),
                              ignore_sigint=name in self.ignore_sigint)
        elif program == "lerobot-pad-eval-suite" and cmd[1] == "run":
            child = FakeEval(self, cmd, dict(env), log)
        else:
            child = FakeDone(self, cmd, dict(env), log)
        self.children.append(child)
        self.clock.children.append(child)
        live = [c for c in self.children if isinstance(c, FakeEval) and c.code is None]
        self.max_live_evals = max(self.max_live_evals, len(live))
        return child

    def of(self, program: str, sub: str | None = None) -> list[FakeChild]:
        return [c for c in self.children if c.program == program and (sub is None or c.cmd[1] == sub)]


@pytest.fixture
def bin_dir(tmp_path: Path) -> Path:
    folder = tmp_path / "bin"
    folder.mkdir()
    for name in ("lerobot-train", "lerobot-pad-collect-metaworld", "lerobot-pad-eval-suite",
                 "lerobot-pad-evaluate-dataset"):
        (folder / name).write_text("#!/bin/sh\nexit 1\n")  # never run: the fake launcher stands in
    return folder


def make_recipe(tmp_path: Path, bin_dir: Path, argv: list[str],
                **launcher_kw) -> tuple[Recipe, FakeLauncher, list[str]]:
    settings, runs, stages = parse_args(["--tasks", TASKS, "--output_dir", str(tmp_path / "out"),
                                         "--bin_dir", str(bin_dir), *argv])
    clock = FakeClock()
    launcher = FakeLauncher(clock, **launcher_kw)
    recipe = Recipe(settings, runs, launch=launcher, clock=clock, sleep=clock.sleep, poll_seconds=5,
                    grace_seconds=0.0)
    return recipe, launcher, stages


def test_help_runs() -> None:
    out = subprocess.run([str(Path(sys.executable).with_name("lerobot-pad-recipe")), "--help"],
                         check=False, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "--extra_run" in out.stdout and "--eval_jobs" in out.stdout


def test_defaults_match_the_former_shell_recipe() -> None:
    settings, runs, stages = parse_args([])
    assert (settings.tasks, settings.episodes_per_task, settings.minutes, settings.preset) == (
        "button-press-topdown-v3,drawer-close-v3,door-close-v3", 20, 40.0, "compact")
    s = settings
    assert (s.eval_episodes, s.eval_jobs, s.eval_batch_size, s.image_size, s.save_freq) == (5, 3, 1, 64, 100)
    assert s.output_dir == Path("outputs/metaworld_cpu") and s.data_root == Path("outputs/metaworld_cpu/data")
    assert stages == ["collect", "train", "eval", "diagnose", "table"]
    assert [r.name for r in runs] == ["pad_action", "pad_pose", "diffusion"]
    for run in runs[:2]:
        assert Path(_flag(list(run.train_args), "--config_path")).is_file()  # configs/ found from the package


def test_command_lines_of_every_stage(tmp_path: Path, bin_dir: Path) -> None:
    recipe, launcher, stages = make_recipe(tmp_path, bin_dir, ["--minutes", "10"])
    assert recipe.run_stages(stages) == 0
    out = tmp_path / "out"

    demos, heldout = (c.cmd for c in launcher.of("lerobot-pad-collect-metaworld"))
    assert demos[1:] == ["--tasks", TASKS, "--episodes_per_task", "20", "--dataset.root", str(out / "data"),
                         "--dataset.repo_id", "local/metaworld_cpu", "--image_size", "64", "--workers", "2"]
    assert heldout[1:] == ["--tasks", TASKS, "--episodes_per_task", "2", "--dataset.root", str(out / "heldout"),
                           "--dataset.repo_id", "local/metaworld_cpu_heldout", "--image_size", "64", "--workers", "2",
                           "--seed", "100000"]
    import draccus

    from lerobot_pad.datasets.metaworld import CollectConfig

    for cmd in (demos, heldout):  # flags the command takes (its settings dataclass, parsed as its CLI does)
        assert draccus.parse(CollectConfig, args=cmd[1:]).episodes_per_task in (20, 2)

    train = {Path(_flag(c.cmd, "--output_dir")).name: c.cmd for c in launcher.of("lerobot-train")}
    assert list(train) == ["pad_action", "pad_pose", "diffusion"]
    for name, cmd in train.items():
        assert cmd[0] == str(bin_dir / "lerobot-train")
        assert _flag(cmd, "--dataset.root") == str(out / "data")
        assert _flag(cmd, "--dataset.repo_id") == "local/metaworld_cpu"
        assert [_flag(cmd, k) for k in ("--save_freq", "--steps", "--num_workers")] == ["100", "1000000", "1"]
        assert _flag(cmd, "--output_dir") == str(out / "train" / name)
        assert len({t.split("=")[0] for t in cmd[1:]}) == len(cmd) - 1  # no flag twice
    pad = [f"--config_path={CONFIGS_DIR / 'pad_metaworld_cpu.json'}",
           "--policy.model_size=compact"]
    assert train["pad_action"][5:] == [*pad, "--save_freq=100", f"--output_dir={out / 'train/pad_action'}"]
    assert train["pad_pose"][5:9] == [*pad, "--policy.pose_target=state", "--policy.executor=pose_controller"]
    dp = train["diffusion"]
    assert json.loads(_flag(dp, "--policy.input_features")) == {
        "observation.image": {"type": "VISUAL", "shape": [3, 64, 64]},
        "observation.state": {"type": "STATE", "shape": [4]}}
    assert _flag(dp, "--policy.type") == "diffusion" and _flag(dp, "--policy.resize_shape") == "[64,64]"

    for c in launcher.of("lerobot-pad-eval-suite", "run"):
        name = _flag(c.cmd, "--name")
        ckpt = out / "train" / name / "checkpoints" / f"{recipe.record['runs'][name]['checkpoint_step']:06d}"
        assert c.cmd[2:] == [f"--policy.path={ckpt / 'pretrained_model'}", "--tasks", TASKS,
                             "--eval.n_episodes", "5", "--eval.batch_size", "1", "--name", name,
                             "--output_dir", str(out / "eval" / name), "--policy.device=cpu",
                             "--image_size=64"]  # the frames the demos stored, as in training
        assert c.log == out / f"eval_{name}.log" and c.env["OMP_NUM_THREADS"] == "1"
    for c in launcher.of("lerobot-pad-evaluate-dataset"):
        assert c.cmd[1:3] == ["--policy.path", recipe.record["runs"][Path(c.cmd[2]).parts[-4]]["checkpoint"]]
        assert c.cmd[3:] == ["--dataset.root", str(out / "heldout"), "--dataset.repo_id",
                             "local/metaworld_cpu_heldout",  # the checkpoint's own solver and steps
                             "--max_frames", "96", "--json",
                             str(out / f"diagnose_{Path(c.cmd[2]).parts[-4]}.json")]
        evaluate_dataset._parser().parse_args(c.cmd[1:])
    (table,) = launcher.of("lerobot-pad-eval-suite", "table")
    results = [f"{n}={out / 'eval' / n}" for n in train]
    assert table.cmd[2:] == ["--results", *results, "--output_dir", str(out)]


def test_runs_start_together_one_thread_and_the_checkpoint_at_the_deadline_is_evaluated(
        tmp_path: Path, bin_dir: Path, capsys) -> None:
    rates = {"pad_action": 1.0, "pad_pose": 0.5, "diffusion": 0.3}  # steps/s: 600, 300, 180 in 10 min
    recipe, launcher, _ = make_recipe(tmp_path, bin_dir, ["--minutes", "10"], rates=rates)
    recipe.run_stages(["train", "eval"])
    trains = launcher.of("lerobot-train")
    assert [c.started for c in trains] == [0.0, 0.0, 0.0]
    assert all(c.env["OMP_NUM_THREADS"] == "1" for c in trains)
    assert all(c.signals == [(signal.SIGINT, 600.0)] for c in trains)  # interrupted at exactly 10 minutes
    runs = recipe.record["runs"]
    steps = {n: runs[n]["checkpoint_step"] for n in rates}
    assert steps == {"pad_action": 600, "pad_pose": 300, "diffusion": 100}
    for name, run in runs.items():  # not the checkpoint saved while shutting down
        assert run["checkpoint_evaluated"] == run["checkpoint"]
        step = f"{run['checkpoint_step']:06d}"
        ckpt = tmp_path.resolve() / f"out/train/{name}/checkpoints/{step}/pretrained_model"
        assert run["checkpoint"] == str(ckpt)
        assert run["train_seconds"] == 600.0 and not run["ended_before_deadline"]
    assert runs["pad_pose"]["last_logged_step"] == "300"
    status = [line for line in capsys.readouterr().out.splitlines() if line.startswith("[")]
    assert len(status) == 9 and "pad_pose step:150 checkpoint 100" in status[4]  # one line a minute


def test_a_child_ignoring_sigint_is_killed(tmp_path: Path, bin_dir: Path) -> None:
    recipe, launcher, _ = make_recipe(tmp_path, bin_dir, ["--minutes", "1"], ignore_sigint={"pad_pose"})
    recipe.run_stages(["train"])
    pose = next(c for c in launcher.of("lerobot-train") if "pad_pose" in c.cmd[-1])
    assert [s for s, _ in pose.signals] == [signal.SIGINT, signal.SIGKILL] and pose.code == -9


def test_ctrl_c_interrupts_every_child(tmp_path: Path, bin_dir: Path) -> None:
    recipe, launcher, _ = make_recipe(tmp_path, bin_dir, ["--minutes", "10"])

    def sleep(seconds: float) -> None:
        launcher.clock.sleep(seconds)
        if launcher.clock.now >= 120:
            raise KeyboardInterrupt

    recipe.sleep = sleep
    with pytest.raises(KeyboardInterrupt):
        recipe.run_stages(["train", "eval"])
    assert all(c.signals[0][0] == signal.SIGINT and c.code is not None for c in launcher.of("lerobot-train"))
    assert not launcher.of("lerobot-pad-eval-suite")
    assert "train" in json.loads((tmp_path / "out/recipe.json").read_text())["stages"]


def test_eval_concurrency_is_bounded(tmp_path: Path, bin_dir: Path) -> None:
    argv = ["--minutes", "1", "--save_freq", "10", "--eval_jobs", "2",
            "--extra_run", "more=--policy.type=diffusion"]
    recipe, launcher, _ = make_recipe(tmp_path, bin_dir, argv)
    assert recipe.run_stages(["train", "eval"]) == 0
    assert len(launcher.of("lerobot-pad-eval-suite", "run")) == 4
    assert launcher.max_live_evals == 2


def test_extra_run_is_parsed_and_run(tmp_path: Path, bin_dir: Path) -> None:
    spec = ("cotrain=--config_path=configs/x.json --dataset.root /data/mixed --dataset.repo_id=local/mixed "
            "--policy.path=outputs/pre/pretrained_model --policy.input_features='{\"a\": 1}'")
    run = Run.parse(spec)
    args = ("--config_path=configs/x.json", "--policy.path=outputs/pre/pretrained_model",
            '--policy.input_features={"a": 1}')
    assert run == Run("cotrain", args, Path("/data/mixed"), "local/mixed")
    config = tmp_path / "x.json"
    config.write_text("{}")
    recipe, launcher, _ = make_recipe(tmp_path, bin_dir, [
        "--runs", "pad_action", "--minutes", "1", "--save_freq", "10",
        "--extra_run",
        f"cotrain=--config_path={config} --dataset.root=/data/mixed --dataset.repo_id=local/mixed",
    ])
    assert [r.name for r in recipe.runs] == ["pad_action", "cotrain"]
    assert recipe.run_stages(["train", "eval"]) == 0
    cmd = launcher.of("lerobot-train")[1].cmd
    dataset = [t for t in cmd if t.startswith("--dataset.")]
    assert dataset == ["--dataset.repo_id=local/mixed", "--dataset.root=/data/mixed"]
    assert recipe.record["runs"]["cotrain"]["success"] == dict.fromkeys(TASKS.split(","), 1.0)

    with pytest.raises(ValueError, match="--save_freq is the recipe's"):
        Run.parse("x=--save_freq=7")
    with pytest.raises(SystemExit):
        parse_args(["--extra_run", "diffusion=--policy.type=diffusion"])  # the name is taken
    assert merge_args(["--a=1", "--b", "2", "--c=3"], ["--b=5"]) == ["--a=1", "--c=3", "--b=5"]


def test_recipe_json(tmp_path: Path, bin_dir: Path) -> None:
    recipe, _, stages = make_recipe(tmp_path, bin_dir, ["--minutes", "2"])
    assert recipe.run_stages(stages) == 0
    record = json.loads((tmp_path / "out/recipe.json").read_text())
    assert record["settings"]["minutes"] == 2.0 and record["settings"]["eval_episodes"] == 5
    assert list(record["stages"]) == ["collect", "train", "eval", "diagnose", "table"]
    assert record["stages"]["train"]["seconds"] == 120.0
    pad = record["runs"]["pad_action"]
    assert (pad["checkpoint_step"], pad["last_logged_step"]) == (100, "120")
    assert pad["success"] == dict.fromkeys(TASKS.split(","), 1.0) and pad["average_success"] == 1.0
    assert record["runs"]["diffusion"]["average_success"] == 0.0
    assert pad["episodes"] == dict.fromkeys(TASKS.split(","), 5)
    assert pad["diagnose_json"] == str(tmp_path / "out/diagnose_pad_action.json")
    assert record["table"][0] == str(tmp_path / "out/success.md")
    assert not list((tmp_path / "out").glob(".*.tmp"))

    # a later eval-only invocation evaluates the checkpoint the train stage recorded
    recipe, launcher, _ = make_recipe(tmp_path, bin_dir, ["--stages", "eval"])
    assert recipe.run_stages(["eval"]) == 0
    evaluated = {_flag(c.cmd, "--name"): _flag(c.cmd, "--policy.path")
                 for c in launcher.of("lerobot-pad-eval-suite")}
    assert evaluated == {n: r["checkpoint"] for n, r in record["runs"].items()}


FAKE_TRAIN = """#!{python}
import os, signal, subprocess, sys, time
from pathlib import Path
out = Path([a for a in sys.argv if a.startswith("--output_dir=")][0].split("=", 1)[1])
(out / "checkpoints/000100/pretrained_model").mkdir(parents=True)
(out / "checkpoints/last").symlink_to("000100")
worker = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])  # a data worker
(out / "facts.txt").write_text(f"{{os.environ.get('OMP_NUM_THREADS')}} {{worker.pid}}")
print("step:100", flush=True)
time.sleep(60)
"""


def _fake_train_bin(tmp_path: Path) -> Path:
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    script = bin_dir / "lerobot-train"
    script.write_text(FAKE_TRAIN.format(python=sys.executable))
    script.chmod(script.stat().st_mode | stat.S_IEXEC)
    return bin_dir


def _assert_gone(pid: str) -> None:
    status = Path(f"/proc/{pid}/status")
    for _ in range(50):
        if not status.exists() or "zombie" in status.read_text():
            return
        time.sleep(0.1)
    os.kill(int(pid), signal.SIGKILL)
    pytest.fail("a run's worker process outlived it")


def test_real_processes_are_interrupted_as_a_group(tmp_path: Path) -> None:
    bin_dir = _fake_train_bin(tmp_path)
    settings = Settings(output_dir=tmp_path / "out", minutes=0.03, bin_dir=bin_dir)
    recipe = Recipe(settings, [Run("a", ("--policy.type=x",)), Run("b", ("--policy.type=y",))],
                    poll_seconds=0.1, grace_seconds=10)
    start = time.monotonic()
    assert recipe.run_stages(["train"]) == 0
    assert time.monotonic() - start < 15
    for name in ("a", "b"):
        run = recipe.record["runs"][name]
        assert (run["checkpoint_step"], run["last_logged_step"]) == (100, "100")
        assert run["train_returncode"] != 0  # interrupted
        threads, worker = (tmp_path / f"out/train/{name}/facts.txt").read_text().split()
        assert threads == "1"
        _assert_gone(worker)  # the data worker got the SIGINT too (its group's)


def test_ctrl_c_of_the_real_command_leaves_no_process(tmp_path: Path) -> None:
    out = tmp_path / "out"
    argv = ["--stages", "train", "--runs", "", "--extra_run", "a=--policy.type=x", "--output_dir", str(out),
            "--bin_dir", str(_fake_train_bin(tmp_path))]
    recipe = subprocess.Popen([sys.executable, "-m", "lerobot_pad_lab.cli.recipe", *argv], stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT, text=True)
    facts = out / "train/a/facts.txt"
    for _ in range(600):
        if facts.exists() and facts.read_text():
            break
        time.sleep(0.1)
    recipe.send_signal(signal.SIGINT)  # what Ctrl-C in a terminal does (the children are in their own groups)
    output, _ = recipe.communicate(timeout=60)
    assert recipe.returncode == 130, output
    assert "interrupted; every child was stopped" in output
    _assert_gone(facts.read_text().split()[1])


def test_last_logged_step_reads_the_progress_bar_and_the_metrics_line(tmp_path: Path) -> None:
    log = tmp_path / "train.log"
    assert last_logged_step(log) is None
    log.write_text("Training:   0%|          | 84/1000000 [04:00<795:37:40,  2.86s/step]")
    assert last_logged_step(log) == "84"
    log.write_text(log.read_text() + "\rINFO 2026-12-13 ot_train.py:435 step:1K smpl:32K ep:40 loss:0.3\n")
    assert last_logged_step(log) == "1K"
    log.write_text(log.read_text() + "Training:   0%|          | 1201/1000000 [40:00<795:37:40,  2.0s/step]")
    assert last_logged_step(log) == "1201"


def test_a_two_stage_run_pretrains_then_adapts_within_the_same_wall_clock(tmp_path: Path, bin_dir: Path) -> None:
    video = tmp_path / "video"
    recipe, launcher, _ = make_recipe(tmp_path, bin_dir, [
        "--minutes", "10", "--runs", "diffusion",
        "--extra_run", f"adapted=--policy.type=pad --dataset.root={video} --dataset.repo_id=local/video",
        "--adapt_run", "adapted=--batch_size=32", "--pretrain_fraction", "0.4",
    ])
    assert recipe.run_stages(["train"]) == 0
    out = tmp_path / "out"
    trains = {Path(_flag(c.cmd, "--output_dir")).name: c for c in launcher.of("lerobot-train")}
    assert list(trains) == ["diffusion", "adapted_pretrain", "adapted"]
    first, second, dp = trains["adapted_pretrain"], trains["adapted"], trains["diffusion"]
    assert _flag(first.cmd, "--dataset.root") == str(video) and first.log == out / "train_adapted_pretrain.log"
    # The first stage ends at 40% of the 10 minutes; the checkpoint it had reached then (not the one saved
    # while shutting down) starts the second stage, on the recipe's demos, in the run's own folder.
    assert first.signals[0] == (signal.SIGINT, 240.0) and second.started == 240.0
    reached = out / "train" / "adapted_pretrain" / "checkpoints" / "000200" / "pretrained_model"
    assert _flag(second.cmd, "--policy.path") == str(reached)
    assert _flag(second.cmd, "--dataset.root") == str(out / "data") and _flag(second.cmd, "--batch_size") == "32"
    assert second.env["OMP_NUM_THREADS"] == "1" and second.log == out / "train_adapted.log"
    # Both runs end at the same deadline; the second stage's checkpoint is the one evaluated.
    assert dp.signals[0][1] == second.signals[0][1] == 600.0
    record = recipe.record["runs"]["adapted"]
    assert record["pretrain_checkpoint"] == str(reached) and record["pretrain_step"] == 200
    assert record["checkpoint"] == str(out / "train" / "adapted" / "checkpoints" / "000300" / "pretrained_model")


def test_children_take_interrupts_even_when_the_recipe_ignores_them(tmp_path: Path) -> None:
    """A recipe started in a shell's background ignores SIGINT; its children must not inherit that, or the
    interrupt that ends their training never reaches them."""
    from lerobot_pad_lab.recipe import launch_process

    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        log = tmp_path / "child.log"
        child = launch_process([sys.executable, "-c", "import signal; print(signal.getsignal(signal.SIGINT))"],
                               dict(os.environ), log)
        assert child.wait(60) == 0
    finally:
        signal.signal(signal.SIGINT, previous)
    assert "default_int_handler" in log.read_text()


def test_the_last_checkpoint_is_found_while_lerobot_moves_its_link(tmp_path):
    """LeRobot unlinks checkpoints/last, then links it to the new save: a look in between is no 'none yet'."""
    import threading

    from lerobot_pad_lab.recipe import last_checkpoint

    checkpoints = tmp_path / "run" / "checkpoints"
    (checkpoints / "000100" / "pretrained_model").mkdir(parents=True)
    assert last_checkpoint(tmp_path / "empty_run") is None  # nothing saved: no wait, no checkpoint
    relink = threading.Timer(0.3, lambda: (checkpoints / "last").symlink_to("000100"))
    relink.start()
    try:
        assert last_checkpoint(tmp_path / "run") == (checkpoints / "000100" / "pretrained_model").resolve()
    finally:
        relink.join()
    assert last_checkpoint(tmp_path / "run", wait_s=0.0) is not None


@pytest.mark.parametrize(("argv", "new"), [(["--eval_episodes", "10"], "--eval.n_episodes"),
                                           (["--dataset_root", "data"], "--dataset.root")])
def test_an_old_recipe_flag_is_refused_with_the_new_one(argv, new, capsys):
    from lerobot_pad_lab.cli.recipe import main

    with pytest.raises(SystemExit) as end:
        main(argv)
    assert end.value.code == 2 and f"is now {new} " in capsys.readouterr().err
