"""The fair comparison of PAD with LeRobot's diffusion policy and ACT on Meta-World, declared as data
before it runs (docs/results.md, "The fair comparison" repeats it):

- two splits that share no task, lerobot-eval seed or training seed: every configuration of every method
  is tried on the tuning split; each method's winner is reported on the held-out split only;
- one budget for all: the same demos (stored at `image_size`), batch size, data workers, CPU-time
  checkpoints (lerobot-pad-train --checkpoint_cpu_minutes) and evaluation episodes;
- the same number of configurations per method (`SWEEPS`), each a few lerobot-train flags that matter
  for that method; what every method shares comes from `Budget` and no configuration may set it.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from lerobot_pad.evaluation.cpu_time import BEFORE_FLAG, MARKS_FLAG, RESUME_FLAG, SPEED_FLAG

METHODS = ("pad", "diffusion", "act")


@dataclass(frozen=True)
class Split:
    """Tasks, the lerobot-eval seed of their episodes, and the training seeds of the runs on them."""

    name: str
    tasks: tuple[str, ...]
    eval_seed: int
    train_seeds: tuple[int, ...]
    demo_seed: int = 0  # lerobot-pad-collect-metaworld --seed of the demos
    scene: str = "default"  # how the env renders its demos and evaluations (lerobot_pad.metaworld.scene)

    @property
    def repo_id(self) -> str:
        return dataset_repo_id(self.name)

    def on_its_frames(self, row: dict, image_size: int) -> bool:
        """Whether an evaluated episode's row was given the split's frames: the env's camera resized to
        `image_size` (the demos'), rendered in the split's scene (a row without one: the default scene)."""
        return row.get("image_size") == image_size and (row.get("scene") or "default") == self.scene


# The tasks PAD's CPU config was tuned on, with the lerobot-eval seed and training seed of those rounds.
TUNING = Split("tuning", ("button-press-topdown-v3", "drawer-close-v3", "door-close-v3"), eval_seed=1000,
               train_seeds=(1000,))
# Easy MT50 tasks no round of tuning trained or evaluated on; rendered in the fast scene (docs/results.md:
# a held-out seed's evaluations cost a few CPU-hours in the env's own, more than a session gives).
HELDOUT = Split("heldout", ("button-press-v3", "handle-press-v3", "plate-slide-v3", "window-open-v3"),
                eval_seed=500_000, train_seeds=(1, 2, 3), scene="fast")
SPLITS = {s.name: s for s in (TUNING, HELDOUT)}


@dataclass(frozen=True)
class Budget:
    """What every method gets, the same for all."""

    image_size: int = 96  # stored camera side: the frames every method reads (each resizes as it is built)
    demos_per_task: int = 20
    batch_size: int = 32
    num_workers: int = 1
    cpu_minutes: tuple[float, ...] = (10.0, 20.0, 40.0)  # held-out runs: checkpoints, the learning curve
    tuning_cpu_minutes: tuple[float, ...] = (10.0, 20.0)  # sweep runs' checkpoints
    tuning_eval_minutes: float = 20.0  # the sweep's checkpoint that is evaluated and chooses the winner
    eval_episodes: int = 10  # per task and checkpoint, held-out
    tuning_eval_episodes: int = 5  # per task, sweep
    resume_cpu_minutes: float = 5.0  # a checkpoint to resume from after a cut, between marks (not counted)


# The flags every run gets from the budget and the split, and those the protocol sets for some runs (which
# episodes, the minutes of a pretraining); a configuration setting any of them is refused.
SHARED_FLAGS = (MARKS_FLAG, SPEED_FLAG, RESUME_FLAG, "--dataset.repo_id", "--dataset.root", "--batch_size",
                "--num_workers", "--seed", "--steps", "--output_dir", "--save_freq", "--dataset.use_imagenet_stats",
                "--policy.device", "--policy.push_to_hub")
RUN_FLAGS = ("--dataset.episodes", BEFORE_FLAG)


def _camera_and_state(image_size: int) -> str:
    """input_features of a LeRobot baseline: the camera and the robot state, as PAD gets (the demos also
    hold the 39-d observation.environment_state, which LeRobot's Meta-World env gives no policy)."""
    return json.dumps({"observation.image": {"type": "VISUAL", "shape": [3, image_size, image_size]},
                       "observation.state": {"type": "STATE", "shape": [4]}})


def sweeps(budget: Budget) -> dict[str, dict[str, tuple[str, ...]]]:
    """{method: {configuration: lerobot-train flags}}: three configurations per method, the first each
    method's usual CPU setting; the others change what matters most for it."""
    inputs = f"--policy.input_features={_camera_and_state(budget.image_size)}"
    dp = ("--policy.type=diffusion", inputs, "--policy.vision_backbone=resnet18",
          "--policy.pretrained_backbone_weights=null", "--policy.use_group_norm=true",  # offline, any LeRobot
          "--policy.down_dims=[64,128,256]", "--policy.n_obs_steps=2", "--policy.horizon=16",
          "--policy.n_action_steps=8", "--policy.num_inference_steps=20", "--policy.scheduler_warmup_steps=100")
    # ACT at its default width (512, feed-forward 3200) takes 6-9 CPU-s a step here: about 150 steps in
    # 20 CPU-minutes. Its CPU size: width 256, feed-forward 1024.
    act = ("--policy.type=act", inputs, "--policy.pretrained_backbone_weights=null", "--policy.dim_model=256",
           "--policy.dim_feedforward=1024", "--policy.optimizer_lr_backbone=1e-4")
    pad = ("--config_path=pad_metaworld_cpu.json",)  # the CPU config (package data), PAD's usual setting
    return {
        "pad": {
            "pad": pad,
            "pad_lr3e-4": (*pad, "--policy.optimizer_lr=3e-4"),
            "pad_actions8": (*pad, "--policy.n_action_steps=8"),
        },
        "diffusion": {
            "dp_64": (*dp, "--policy.resize_shape=[64,64]", "--policy.crop_shape=[56,56]",
                      "--policy.optimizer_lr=1e-4"),
            "dp_64_lr1e-3": (*dp, "--policy.resize_shape=[64,64]", "--policy.crop_shape=[56,56]",
                             "--policy.optimizer_lr=1e-3"),
            "dp_96": (*dp, "--policy.resize_shape=[96,96]", "--policy.crop_shape=[84,84]",
                      "--policy.optimizer_lr=1e-4"),
        },
        "act": {
            "act_chunk20": (*act, "--policy.chunk_size=20", "--policy.n_action_steps=20",
                            "--policy.optimizer_lr=1e-4"),
            "act_chunk20_novae": (*act, "--policy.chunk_size=20", "--policy.n_action_steps=20",
                                  "--policy.use_vae=false", "--policy.optimizer_lr=1e-4"),
            "act_chunk50": (*act, "--policy.chunk_size=50", "--policy.n_action_steps=50",
                            "--policy.optimizer_lr=1e-4"),
        },
    }


@dataclass(frozen=True)
class TrainingRun:
    """One lerobot-pad-train run of the protocol. The sweep's and the held-out runs set the first four
    fields; an experiment built on them (lerobot_pad.evaluation.few_demo) also sets the others."""

    split: Split  # evaluated on its tasks with its seed
    method: str
    config: str
    seed: int
    flags: tuple[str, ...] | None = None  # the configuration's flags (default: sweeps()[method][config])
    dataset: str | None = None  # its dataset, a folder of the data root (default: the split's name)
    video_only: bool = False  # train on a co-training mixture's video episodes only (a pretraining)
    marks: tuple[float, ...] | None = None  # CPU-minute checkpoints (default: the split's)
    eval_marks: tuple[float, ...] | None = None  # the marks evaluated in the env (default: the split's)
    start: TrainingRun | None = None  # starts from this run's last checkpoint, its CPU minutes counted
    offline: bool = False  # also measured offline at every mark (lerobot-pad-evaluate-dataset)

    @property
    def name(self) -> str:
        return f"{self.split.name}/{self.config}/seed{self.seed}"

    @property
    def dataset_name(self) -> str:
        return self.dataset or self.split.name


def dataset_repo_id(name: str) -> str:
    """The repo id of the benchmark's dataset in the data root's folder `name`."""
    return f"local/fair_{name}"


def run_marks(run: TrainingRun, budget: Budget) -> tuple[float, ...]:
    """The CPU minutes at which `run` checkpoints."""
    if run.marks is not None:
        return run.marks
    return budget.tuning_cpu_minutes if run.split == TUNING else budget.cpu_minutes


def run_eval_marks(run: TrainingRun, budget: Budget) -> tuple[float, ...]:
    """The marks whose checkpoints `run` evaluates in the env."""
    if run.eval_marks is not None:
        return run.eval_marks
    return (budget.tuning_eval_minutes,) if run.split == TUNING else budget.cpu_minutes


def train_flags(run: TrainingRun, budget: Budget, data_root: Path, configs_dir: Path,
                output_dir: Path, cpu_speed: float = 1.0, episodes: Sequence[int] | None = None,
                start_checkpoint: Path | None = None, start_minutes: float | None = None) -> list[str]:
    """lerobot-pad-train's flags for `run`: the configuration's (or, for a run with a `start`, the
    `start_checkpoint` to fine-tune, reached after `start_minutes`), then the shared ones from the budget,
    `episodes` of the dataset when given; the last two are the CPU marks and this machine's speed
    (lerobot_pad.evaluation.cpu_speed)."""
    flags = list(run.flags if run.flags is not None else sweeps(budget)[run.method][run.config])
    for name in (flag.split("=", 1)[0] for flag in flags):
        if name in SHARED_FLAGS:
            raise ValueError(f"{run.config}: {name} is the budget's, the same for every method")
        if name in RUN_FLAGS:
            raise ValueError(f"{run.config}: {name} is set by the protocol for the runs that need it")
    if run.start is not None:
        if start_checkpoint is None or start_minutes is None:
            raise ValueError(f"{run.config} starts from {run.start.name}: pass its checkpoint and CPU minutes")
        # the policy and its settings come from the checkpoint; only the configuration's own extras stay
        flags = [f"--policy.path={start_checkpoint}",
                 *(f for f in flags if not f.startswith(("--config_path=", "--policy.type=")))]
    flags = [f"--config_path={configs_dir / f.split('=', 1)[1]}" if f.startswith("--config_path=") else f
             for f in flags]
    if episodes is not None:
        flags.append(f"--dataset.episodes=[{','.join(str(e) for e in episodes)}]")
    before = [f"{BEFORE_FLAG}={start_minutes:g}"] if run.start is not None else []
    return [*flags, f"--dataset.repo_id={dataset_repo_id(run.dataset_name)}",
            f"--dataset.root={data_root / run.dataset_name}",
            f"--batch_size={budget.batch_size}", f"--num_workers={budget.num_workers}", f"--seed={run.seed}",
            "--steps=100000000", "--dataset.use_imagenet_stats=false", "--policy.device=cpu",
            "--policy.push_to_hub=false", "--log_freq=100", f"--output_dir={output_dir}",
            f"{RESUME_FLAG}={budget.resume_cpu_minutes:g}", *before,
            f"{MARKS_FLAG}={','.join(f'{m:g}' for m in run_marks(run, budget))}",
            f"{SPEED_FLAG}={cpu_speed:g}"]


def tuning_runs(budget: Budget) -> list[TrainingRun]:
    """Every configuration of every method, on the tuning split, interleaved by method."""
    table = sweeps(budget)
    configs = [[(m, c) for c in table[m]] for m in METHODS]
    return [TrainingRun(TUNING, m, c, seed) for row in zip(*configs, strict=True) for m, c in row
            for seed in TUNING.train_seeds]


def heldout_runs(winners: dict[str, str]) -> list[TrainingRun]:
    """Each method's winning configuration on the held-out split, every training seed, seed-major (the
    first seed of every method finishes first)."""
    return [TrainingRun(HELDOUT, m, winners[m], seed) for seed in HELDOUT.train_seeds for m in METHODS]
