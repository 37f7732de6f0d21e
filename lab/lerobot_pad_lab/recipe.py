"""The Meta-World CPU recipe as runs (data) and processes: collect expert demos, train every run at the
same time for the same wall clock, evaluate the last checkpoint each reached by then with lerobot-eval,
measure it offline on held-out demos, tabulate, and record it all in <output_dir>/recipe.json.

Children are the installed console scripts next to the Python running this (lerobot-train,
lerobot-pad-eval-suite, ...), started and stopped as lerobot_pad_lab.processes does.
"""

from __future__ import annotations

import json
import re
import shlex
import shutil
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from lerobot_pad.atomic import write_text
from lerobot_pad.evaluation.suite import per_task_success
from lerobot_pad_lab.processes import Child, Launch, child_env, launch_process, stop
from lerobot_pad_lab.protocol import CONFIGS_DIR

STAGES = ("collect", "train", "eval", "diagnose", "table")
DEFAULT_TASKS = "button-press-topdown-v3,drawer-close-v3,door-close-v3"
DEFAULT_RUNS = ("pad_action", "pad_pose", "diffusion")
TRAIN_STEPS = 1_000_000  # never reached: the wall clock ends training
HELDOUT_EPISODES, HELDOUT_SEED = 2, 100_000  # per task, for the offline figures
RECIPE_FLAGS = ("--save_freq", "--output_dir")  # the same for every run: set by the recipe only
# The shipped train configs (package data; `configs/` in a checkout links here).


class RecipeError(RuntimeError):
    """A problem the user can fix; the message says how."""


def _flags(args: Sequence[str]) -> list[tuple[str, list[str]]]:
    """[(key, tokens)] of a lerobot-train argument list: `--a.b=c` and `--a.b c` both give key `--a.b`."""
    out: list[tuple[str, list[str]]] = []
    for token in args:
        if token.startswith("--") or not out:
            out.append((token.split("=", 1)[0], [token]))
        else:
            out[-1][1].append(token)
    return out


def merge_args(defaults: Sequence[str], overrides: Sequence[str]) -> list[str]:
    """`defaults` without the flags `overrides` sets, then `overrides` (no flag given twice)."""
    keys = {key for key, _ in _flags(overrides)}
    return [t for key, tokens in _flags(defaults) if key not in keys for t in tokens] + list(overrides)


@dataclass(frozen=True)
class Run:
    """One lerobot-train run of the recipe. `dataset_root`/`repo_id` None: the recipe's demos.

    A run with `adapt` has two stages in its wall clock (the paper's pretrain-then-adapt): its own
    arguments train for `pretrain_fraction` of the minutes (into train/<name>_pretrain), then the last
    checkpoint reached is fine-tuned with `lerobot-train --policy.path=<it>` and `adapt`'s arguments
    for the rest (into train/<name>, the folder evaluated)."""

    name: str
    train_args: tuple[str, ...]
    dataset_root: Path | None = None
    repo_id: str | None = None
    adapt: Run | None = None
    pretrain_fraction: float = 0.5

    def __post_init__(self) -> None:
        if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_.-]*", self.name):
            raise ValueError(f"run name {self.name!r}: use letters, digits, '_', '.', '-' (it names folders)")
        for key, _ in _flags(self.train_args):
            if key in RECIPE_FLAGS:
                raise ValueError(f"run {self.name}: {key} is the recipe's, the same for every run; drop it "
                                 f"from the run's arguments (the recipe has --{key[2:]})")

    @classmethod
    def parse(cls, spec: str) -> Run:
        """'NAME=ARGS' (a lerobot-train argument string); --dataset.root/--dataset.repo_id name its data."""
        name, sep, text = spec.partition("=")
        if not sep or not name:
            raise ValueError(f"--extra_run {spec!r}: expected NAME='lerobot-train arguments'")
        args, dataset = [], {}
        for key, tokens in _flags(shlex.split(text)):
            value = tokens[0].split("=", 1)[1] if "=" in tokens[0] else " ".join(tokens[1:])
            if key in ("--dataset.root", "--dataset.repo_id"):
                dataset[key] = value
            else:
                args += tokens
        root = dataset.get("--dataset.root")
        return cls(name, tuple(args), Path(root) if root else None, dataset.get("--dataset.repo_id"))


def registered_runs(preset: str, image_size: int, configs_dir: Path) -> dict[str, Run]:
    """The recipe's runs: PAD with its action queue, PAD with pose targets and the controller (both the
    CPU config at the `preset` size), and LeRobot's diffusion policy of comparable size."""
    pad = (f"--config_path={configs_dir / 'pad_metaworld_cpu.json'}", f"--policy.model_size={preset}")
    # The diffusion policy would use every dataset feature, the 39-d observation.environment_state that
    # LeRobot's Meta-World env does not give at evaluation included: camera and robot state only, like PAD.
    dp_inputs = {"observation.image": {"type": "VISUAL", "shape": [3, image_size, image_size]},
                 "observation.state": {"type": "STATE", "shape": [4]}}
    runs = [
        Run("pad_action", pad),
        Run("pad_pose", (*pad, "--policy.pose_target=state", "--policy.executor=pose_controller")),
        Run("diffusion", (
            "--policy.type=diffusion", "--policy.vision_backbone=resnet18", "--policy.down_dims=[32,64,128]",
            f"--policy.resize_shape=[{image_size},{image_size}]", "--policy.crop_ratio=1.0",
            "--policy.num_inference_steps=20", "--policy.device=cpu", "--policy.push_to_hub=false",
            "--policy.pretrained_backbone_weights=null", "--policy.use_group_norm=true",  # the same DP on every LeRobot
            "--policy.scheduler_warmup_steps=100", "--dataset.use_imagenet_stats=false", "--batch_size=32",
            f"--policy.input_features={json.dumps(dp_inputs)}", "--log_freq=200")),
    ]
    return {run.name: run for run in runs}


@dataclass
class Settings:
    """The recipe's knobs (the command's flags)."""

    tasks: str = DEFAULT_TASKS
    episodes_per_task: int = 20
    minutes: float = 40.0
    preset: str = "compact"
    eval_episodes: int = 5
    eval_jobs: int = 3
    # lerobot-eval's --eval.batch_size. 1: episodes one after another, so one that succeeds ends early;
    # LeRobot's vector env steps (and renders) every env until the last one is done.
    eval_batch_size: int = 1
    image_size: int = 64
    output_dir: Path = Path("outputs/metaworld_cpu")
    save_freq: int = 100
    dataset_root: Path | None = None  # None: <output_dir>/data
    repo_id: str = "local/metaworld_cpu"
    configs_dir: Path = CONFIGS_DIR
    bin_dir: Path = field(default_factory=lambda: Path(sys.executable).parent)

    @property
    def data_root(self) -> Path:
        return self.dataset_root or self.output_dir / "data"

    @property
    def heldout_root(self) -> Path:
        return self.output_dir / "heldout"


def last_checkpoint(train_dir: Path, wait_s: float = 2.0) -> Path | None:
    """The pretrained_model folder `checkpoints/last` points at (LeRobot moves it after a complete save).

    LeRobot moves the link by unlinking it and linking again: when saved checkpoints exist but the link
    does not, this waits up to `wait_s` for it to come back rather than reading "no checkpoint"."""
    checkpoints = train_dir / "checkpoints"
    last = checkpoints / "last"
    deadline = time.monotonic() + wait_s
    while True:
        model = last.resolve() / "pretrained_model"
        if last.exists() and model.is_dir():
            return model
        saved = checkpoints.is_dir() and any(p.name.isdigit() for p in checkpoints.iterdir())
        if not saved or time.monotonic() > deadline:
            return None
        time.sleep(0.05)


def checkpoint_step(checkpoint: Path | None) -> int | None:
    return int(checkpoint.parent.name) if checkpoint and checkpoint.parent.name.isdigit() else None


def last_logged_step(log: Path) -> str | None:
    """The newest step of a lerobot-train log: its progress bar's 'n/total' (exact) or its metrics line's
    `step:` (every log_freq steps, rounded: '1K' is 1000 to 1999), whichever comes last."""
    text = log.read_text(errors="replace") if log.exists() else ""
    matches = list(re.finditer(r"\bstep:(\S+)|\| *(\d+)/\d+ \[", text))
    return (matches[-1].group(1) or matches[-1].group(2)) if matches else None


def write_json_atomically(path: Path, data: Mapping[str, Any]) -> None:
    write_text(path, json.dumps(data, indent=2, default=str) + "\n")


class Recipe:
    """Runs the stages; `launch`, `clock` and `sleep` are injectable (tests give fakes)."""

    def __init__(self, settings: Settings, runs: Sequence[Run], launch: Launch = launch_process,
                 clock: Callable[[], float] = time.monotonic, sleep: Callable[[float], None] = time.sleep,
                 poll_seconds: float = 1.0, status_seconds: float = 60.0, grace_seconds: float = 60.0,
                 ) -> None:
        self.s, self.runs = settings, list(runs)
        self.launch, self.clock, self.sleep = launch, clock, sleep
        self.poll_seconds, self.status_seconds = poll_seconds, status_seconds
        self.grace_seconds = grace_seconds  # from SIGINT to SIGKILL
        self.out = settings.output_dir
        self.path = self.out / "recipe.json"
        self.record: dict[str, Any] = json.loads(self.path.read_text()) if self.path.exists() else {}
        self.record["settings"] = asdict(settings)
        self.record.setdefault("stages", {})
        self.record.setdefault("runs", {})
        self.failures: list[str] = []

    # -- helpers ---------------------------------------------------------------------------------
    def script(self, name: str) -> str:
        path = self.s.bin_dir / name
        if not path.exists():
            raise RecipeError(f"{path} not found: install this project in the Python running the recipe "
                              f"(pip install -e .) or point --bin_dir at the folder holding {name}")
        return str(path)

    def env(self, one_thread: bool) -> dict[str, str]:
        return child_env(one_thread)

    def run_record(self, name: str) -> dict[str, Any]:
        return self.record["runs"].setdefault(name, {})

    def save(self) -> None:
        write_json_atomically(self.path, self.record)

    def run_all(self, jobs: Sequence[tuple[str, list[str], Path | None]], parallel: int,
                one_thread: bool) -> dict[str, int]:
        """Runs (name, cmd, log) jobs, at most `parallel` at once; returns their exit codes."""
        pending, live, codes = list(jobs), {}, {}
        start = self.clock()
        next_status = start + self.status_seconds
        try:
            while pending or live:
                if len(jobs) > 1 and self.clock() >= next_status:
                    waiting = ", ".join(j[0] for j in pending) or "-"
                    print(f"[{(self.clock() - start) / 60:5.1f} min] running: {', '.join(live)}; "
                          f"done: {', '.join(codes) or '-'}; waiting: {waiting}", flush=True)
                    next_status += self.status_seconds
                while pending and len(live) < parallel:
                    name, cmd, log = pending.pop(0)
                    print("+", shlex.join(cmd) + (f"  > {log}" if log else ""), flush=True)
                    live[name] = self.launch(cmd, self.env(one_thread), log)
                for name, child in list(live.items()):
                    if (code := child.poll()) is not None:
                        codes[name] = code
                        del live[name]
                if live:
                    self.sleep(self.poll_seconds)
        finally:
            stop(list(live.values()), self.grace_seconds)
        return codes

    def checkpoint_of(self, name: str) -> Path | None:
        """The checkpoint the train stage chose (the last one reached at the deadline), else `last`."""
        record = self.record["runs"].get(name, {})
        if "checkpoint" in record:  # None: none reached by the deadline (a later save does not count)
            return Path(record["checkpoint"]) if record["checkpoint"] else None
        found = last_checkpoint(self.out / "train" / name)
        if found:
            print(f"{name}: no checkpoint recorded by a train stage in {self.path}: using {found}")
        return found

    # -- stages ----------------------------------------------------------------------------------
    def collect(self) -> None:
        collect, s = self.script("lerobot-pad-collect-metaworld"), self.s
        common = ["--image_size", str(s.image_size), "--workers", "2"]
        jobs = [
            ("demos", [collect, "--tasks", s.tasks, "--episodes_per_task", str(s.episodes_per_task),
                       "--dataset.root", str(s.data_root), "--dataset.repo_id", s.repo_id, *common], None),
            ("heldout", [collect, "--tasks", s.tasks, "--episodes_per_task", str(HELDOUT_EPISODES),
                         "--dataset.root", str(s.heldout_root), "--dataset.repo_id", f"{s.repo_id}_heldout", *common,
                         "--seed", str(HELDOUT_SEED)], None),
        ]
        for job in jobs:  # one after the other: each renders on every core
            if self.run_all([job], 1, one_thread=False)[job[0]] != 0:
                raise RecipeError(f"collecting the {job[0]} failed (its output is above); fix it and rerun: "
                                   "collection resumes in the same --dataset.root")

    def train_command(self, run: Run, output: str | None = None, pretrained: Path | None = None) -> list[str]:
        """lerobot-train for `run` into train/<output or run.name>, fine-tuning `pretrained` if given."""
        defaults = [f"--dataset.repo_id={run.repo_id or self.s.repo_id}",
                    f"--dataset.root={run.dataset_root or self.s.data_root}", f"--steps={TRAIN_STEPS}",
                    "--num_workers=1"]
        start = [f"--policy.path={pretrained}"] if pretrained else []
        fixed = [f"--save_freq={self.s.save_freq}", f"--output_dir={self.out / 'train' / (output or run.name)}"]
        return [self.script("lerobot-train"), *start, *merge_args(defaults, run.train_args), *fixed]

    def first_stage(self, run: Run) -> str:
        """The train/ folder and log name of a run's first stage."""
        return f"{run.name}_pretrain" if run.adapt else run.name

    def status(self, elapsed: float) -> str:
        parts = []
        for run in self.runs:
            stage = run.name if (self.out / f"train_{run.name}.log").exists() else self.first_stage(run)
            step = last_logged_step(self.out / f"train_{stage}.log")
            ckpt = checkpoint_step(last_checkpoint(self.out / "train" / stage))
            parts.append(f"{run.name} step:{step or '-'} checkpoint {ckpt if ckpt is not None else '-'}")
        return f"[{elapsed / 60:5.1f}/{self.s.minutes:g} min] " + " | ".join(parts)

    def train(self) -> None:
        """Every run at once, one thread each, for exactly --minutes; then SIGINT. The checkpoint each
        reached at the deadline is recorded (a save finishing during the shutdown is not used). A run
        with `adapt` switches to its second stage at its share of the minutes."""
        runs = {run.name: run for run in self.runs}
        commands = {name: self.train_command(run, self.first_stage(run)) for name, run in runs.items()}
        for name, cmd in commands.items():
            for key, tokens in _flags(cmd[1:]):
                if key != "--config_path":
                    continue
                config = Path(tokens[0].partition("=")[2] or tokens[-1])
                if not config.is_file():
                    raise RecipeError(f"run {name}: no config {config}: point --configs_dir at this "
                                      "repository's configs/ (or fix the run's --config_path)")
            for folder in {name, self.first_stage(runs[name])}:  # lerobot-train refuses to reuse one
                shutil.rmtree(self.out / "train" / folder, ignore_errors=True)
        env, children = self.env(one_thread=True), {}
        start = self.clock()
        deadline, next_status = start + 60 * self.s.minutes, start + self.status_seconds
        switch = {n: start + 60 * self.s.minutes * r.pretrain_fraction for n, r in runs.items() if r.adapt}
        pretrained: dict[str, Path | None] = {}
        try:
            for name, cmd in commands.items():
                log = self.out / f"train_{self.first_stage(runs[name])}.log"
                print("+", shlex.join(cmd), f" > {log}", flush=True)
                children[name] = self.launch(cmd, env, log)
            # every child polled each time (an early exit is noticed); ends at the deadline or when all ended
            while (now := self.clock()) < deadline and None in [c.poll() for c in children.values()]:
                for name in [n for n, at in switch.items() if now >= at]:
                    del switch[name]
                    pretrained[name] = self.adapt(runs[name], children, env)
                if now >= next_status:
                    print(self.status(now - start), flush=True)
                    next_status += self.status_seconds
                self.sleep(min(self.poll_seconds, deadline - now, *(at - now for at in switch.values())))
            elapsed = self.clock() - start
            reached = {name: last_checkpoint(self.out / "train" / name) for name in children}
            ended = {name: c.poll() for name, c in children.items()}
        finally:
            stop(list(children.values()), self.grace_seconds)
        for name, child in children.items():
            log, ckpt = self.out / f"train_{name}.log", reached[name]
            self.record["runs"][name] = {}  # a new training: earlier evaluations are stale
            self.run_record(name).update(
                train_command=commands[name], train_log=str(log), train_seconds=round(elapsed, 1),
                train_returncode=child.poll(), ended_before_deadline=ended[name] is not None,
                last_logged_step=last_logged_step(log), checkpoint=str(ckpt) if ckpt else None,
                checkpoint_step=checkpoint_step(ckpt))
            if name in pretrained:
                first = pretrained[name]
                self.run_record(name).update(pretrain_checkpoint=str(first) if first else None,
                                             pretrain_step=checkpoint_step(first))
            print(f"{name}: last logged step:{last_logged_step(log) or 'none'}, checkpoint at the deadline: "
                  f"{ckpt or 'none'}")
            if ended[name] not in (None, 0) or ckpt is None:
                self.failures.append(f"train {name}")
                print(f"  {name} {'ended early' if ended[name] else 'reached no checkpoint'}: see {log}")

    def adapt(self, run: Run, children: dict[str, Child], env: Mapping[str, str]) -> Path | None:
        """Ends `run`'s first stage and starts its second from the last checkpoint the first reached."""
        first = last_checkpoint(self.out / "train" / self.first_stage(run))
        stop([children[run.name]], self.grace_seconds)
        print(f"{run.name}: first stage ended at checkpoint {first or 'none'}", flush=True)
        if first is None:  # the run then reaches no checkpoint of its own and is reported as failed
            return None
        cmd = self.train_command(run.adapt, run.name, pretrained=first)
        log = self.out / f"train_{run.name}.log"
        print("+", shlex.join(cmd), f" > {log}", flush=True)
        children[run.name] = self.launch(cmd, env, log)
        return first

    def evaluate(self) -> None:
        suite, jobs = self.script("lerobot-pad-eval-suite"), []
        for run in self.runs:
            ckpt, eval_dir = self.checkpoint_of(run.name), self.out / "eval" / run.name
            if ckpt is None:
                print(f"no checkpoint for {run.name}: train it first")
                self.failures.append(f"eval {run.name}")
                continue
            shutil.rmtree(eval_dir, ignore_errors=True)  # no stale eval_info.json
            log, n = self.out / f"eval_{run.name}.log", str(self.s.eval_episodes)
            record = self.run_record(run.name)
            for key in ("success", "episodes", "average_success", "eval_returncode"):
                record.pop(key, None)
            record.update(checkpoint_evaluated=str(ckpt), eval_log=str(log))
            jobs.append((run.name, [suite, "run", f"--policy.path={ckpt}", "--tasks", self.s.tasks,
                                    "--eval.n_episodes", n, "--eval.batch_size", str(self.s.eval_batch_size),
                                    "--name", run.name,
                                    "--output_dir", str(eval_dir), "--policy.device=cpu",
                                    f"--image_size={self.s.image_size}"], log))  # the demos' frames
        codes = self.run_all(jobs, self.s.eval_jobs, one_thread=True)
        for name, code in codes.items():
            record = self.run_record(name)
            record["eval_returncode"] = code
            if code != 0:
                print(f"eval of {name} failed: see {self.out / f'eval_{name}.log'}")
                self.failures.append(f"eval {name}")
                continue
            table = per_task_success(self.out / "eval" / name)
            record["success"] = {task: rate for task, (rate, _) in table.items()}
            record["episodes"] = {task: n for task, (_, n) in table.items()}
            record["average_success"] = sum(record["success"].values()) / len(table)
            print(f"{name}: average success {100 * record['average_success']:.1f}% ({record['success']})")

    def diagnose(self) -> None:
        """Offline, on the held-out demos against model-free baselines (one run at a time), each checkpoint
        with the solver and steps it acts with."""
        tool = self.script("lerobot-pad-evaluate-dataset")
        for run in self.runs:
            ckpt = self.checkpoint_of(run.name)
            if ckpt is None:
                continue
            figures, report = self.out / f"diagnose_{run.name}.json", self.out / f"diagnose_{run.name}.txt"
            figures.unlink(missing_ok=True)
            cmd = [tool, "--policy.path", str(ckpt), "--dataset.root", str(self.s.heldout_root),
                   "--dataset.repo_id", f"{self.s.repo_id}_heldout", "--max_frames", "96", "--json", str(figures)]
            code = self.run_all([(run.name, cmd, report)], 1, one_thread=False)[run.name]
            print(report.read_text(errors="replace") if report.exists() else "", end="")
            self.run_record(run.name).update(diagnose_json=str(figures) if code == 0 else None,
                                             diagnose_returncode=code)
            if code != 0:
                print(f"diagnosing {run.name} failed: see {report}")
                self.failures.append(f"diagnose {run.name}")

    def table(self) -> None:
        results = [f"{r.name}={self.out / 'eval' / r.name}" for r in self.runs
                   if (self.out / "eval" / r.name / "eval_info.json").exists()]
        if not results:
            raise RecipeError(f"no evaluation results in {self.out / 'eval'}: run the eval stage first "
                               f"(see {self.out}/eval_*.log)")
        cmd = [self.script("lerobot-pad-eval-suite"), "table", "--results", *results,
               "--output_dir", str(self.out)]
        if self.run_all([("table", cmd, None)], 1, one_thread=False)["table"] != 0:
            raise RecipeError("lerobot-pad-eval-suite table failed (its output is above)")
        self.record["table"] = [str(self.out / f"success.{ext}") for ext in ("md", "csv", "png")]

    def run_stages(self, stages: Sequence[str]) -> int:
        """Runs `stages` in the recipe's order, rewriting recipe.json after each; returns the exit status."""
        unknown = set(stages) - set(STAGES)
        if unknown:
            raise ValueError(f"unknown stages {sorted(unknown)}: choose among {', '.join(STAGES)}")
        self.out.mkdir(parents=True, exist_ok=True)
        for stage in (s for s in STAGES if s in stages):
            print(f"\n=== {stage} " + "=" * (60 - len(stage)), flush=True)
            start = self.clock()
            try:
                getattr(self, {"eval": "evaluate"}.get(stage, stage))()
            finally:
                self.record["stages"][stage] = {"seconds": round(self.clock() - start, 1),
                                                "finished": time.strftime("%Y-%m-%dT%H:%M:%S")}
                self.save()
        print(f"\nwrote {self.path}" + (f"; failed: {', '.join(self.failures)}" if self.failures else ""))
        return 1 if self.failures else 0
