"""The fair comparison of PAD with LeRobot's diffusion policy and ACT on Meta-World, declared as data
before it runs (docs/experiments/comparison.md repeats it):

- two splits that share no task, lerobot-eval seed or training seed: every configuration of every method
  is tried on the tuning split with two training seeds; each method's winner, and PAD's without its image
  half (`pose_only`), is reported on the held-out split only, with five;
- one budget for all: the same demos (stored at each configuration's own side, `frame_side`), batch size,
  data workers, CPU-time checkpoints (lerobot-pad-train --checkpoint_cpu_minutes) and evaluation episodes;
- the same number of configurations per method (`sweeps`), each a few lerobot-train flags that matter
  for that method; what every method shares comes from `Budget` and no configuration may set it;
- the methods' order rotates from seed to seed (`rotated`), and each PAD run builds its own latent cache
  (`latent_cache_dir`).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import lerobot_pad
from lerobot_pad_lab.cpu_time import BEFORE_FLAG, MARKS_FLAG, RESUME_FLAG, SPEED_FLAG

CONFIGS_DIR = Path(lerobot_pad.__file__).resolve().parent / "configs"  # the plugin's packaged configs
METHODS = ("pad", "diffusion", "act")
POSE_ONLY = "pad_pose_only"  # the held-out runs' ablation: PAD's winner without its image half (`pose_only`)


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


# The tasks PAD's CPU config was tuned on. Since the review of 2026-12-25 (docs/results.md, "The comparison
# under review") the sweep renders the fast scene, as the held-out split does, so that winners are chosen on
# the frames they are reported on, and every configuration trains with two seeds.
TUNING = Split("tuning", ("button-press-topdown-v3", "drawer-close-v3", "door-close-v3"), eval_seed=1000,
               train_seeds=(1000, 1001), scene="fast")
# Easy MT50 tasks no round of tuning trained or evaluated on; rendered in the fast scene (docs/results.md:
# a held-out seed's evaluations cost a few CPU-hours in the env's own, more than a session gives).
HELDOUT = Split("heldout", ("button-press-v3", "handle-press-v3", "plate-slide-v3", "window-open-v3"),
                eval_seed=500_000, train_seeds=(1, 2, 3, 4, 5), scene="fast")
SPLITS = {s.name: s for s in (TUNING, HELDOUT)}


@dataclass(frozen=True)
class Budget:
    """What every method gets, the same for all. The side of the camera frames is each configuration's own
    (`frame_side`): the demos it trains on are stored at that side, and lerobot-eval resizes the env's
    camera to it."""

    image_size: int = 96  # the frames of a configuration whose name gives no side (the 2026-12-22 protocol's)
    demos_per_task: int = 20
    batch_size: int = 32
    num_workers: int = 1
    cpu_minutes: tuple[float, ...] = (10.0, 20.0, 40.0)  # held-out runs: checkpoints, the learning curve
    tuning_cpu_minutes: tuple[float, ...] = (10.0, 20.0)  # sweep runs' checkpoints
    tuning_eval_minutes: float = 20.0  # the sweep's checkpoint that is evaluated and chooses the winner
    eval_episodes: int = 10  # per task and checkpoint, held-out
    tuning_eval_episodes: int = 10  # per task, sweep
    resume_cpu_minutes: float = 5.0  # a checkpoint to resume from after a cut, between marks (not counted)


# The flags every run gets from the budget and the split, and those the protocol sets for some runs (which
# episodes, the minutes of a pretraining, PAD's own latent cache); a configuration setting any of them is
# refused.
SHARED_FLAGS = (MARKS_FLAG, SPEED_FLAG, RESUME_FLAG, "--dataset.repo_id", "--dataset.root", "--batch_size",
                "--num_workers", "--seed", "--steps", "--output_dir", "--save_freq", "--dataset.use_imagenet_stats",
                "--policy.device", "--policy.push_to_hub", "--policy.latent_cache")
RUN_FLAGS = ("--dataset.episodes", BEFORE_FLAG)
FRAME_SIDES = (32, 48, 64, 96)  # the sides a configuration's name may end with


def frame_side(config: str, budget: Budget) -> int:
    """The side of the camera frames configuration `config` reads: the number its name ends with
    (`dp_48`: demos stored at 48x48, the env's camera resized to 48x48), else the budget's."""
    tail = config.rsplit("_", 1)[-1]
    return int(tail) if tail.isdigit() and int(tail) in FRAME_SIDES else budget.image_size


def _camera_and_state(image_size: int) -> str:
    """input_features of a LeRobot baseline: the camera and the robot state, as PAD gets (the demos also
    hold the 39-d observation.environment_state, which LeRobot's Meta-World env gives no policy)."""
    return json.dumps({"observation.image": {"type": "VISUAL", "shape": [3, image_size, image_size]},
                       "observation.state": {"type": "STATE", "shape": [4]}})


def _dp(side: int, *extra: str) -> tuple[str, ...]:
    """LeRobot's diffusion policy reading `side`-pixel frames (a random crop of 7/8 of them), ResNet18 from
    scratch with group norm, DDIM in 10 steps, a 25-step warm-up (at most 5% of its steps at the first
    mark at any side swept: 207-1448 steps at 10 CPU-minutes in the pilots)."""
    crop = side * 7 // 8
    return ("--policy.type=diffusion", f"--policy.input_features={_camera_and_state(side)}",
            "--policy.vision_backbone=resnet18", "--policy.pretrained_backbone_weights=null",
            "--policy.use_group_norm=true", "--policy.down_dims=[64,128,256]", "--policy.n_obs_steps=2",
            "--policy.horizon=16", "--policy.n_action_steps=8", "--policy.noise_scheduler_type=DDIM",
            "--policy.num_inference_steps=10", "--policy.scheduler_warmup_steps=25", "--policy.optimizer_lr=1e-4",
            f"--policy.resize_shape=[{side},{side}]", f"--policy.crop_shape=[{crop},{crop}]", *extra)


def _act(side: int, *extra: str) -> tuple[str, ...]:
    """LeRobot's ACT on `side`-pixel demos (it does not resize), ResNet18 from scratch (LeRobot keeps its
    FrozenBatchNorm2d, with no flag to change it), width 256 and feed-forward 1024 (at LeRobot's default
    512/3200 a step took 6-9 CPU-seconds at 96 px), chunk 20 without the VAE (the 2026-12-22 sweep's
    winner), lr 1e-4 and backbone lr 1e-4."""
    return ("--policy.type=act", f"--policy.input_features={_camera_and_state(side)}",
            "--policy.pretrained_backbone_weights=null", "--policy.dim_model=256", "--policy.dim_feedforward=1024",
            "--policy.optimizer_lr_backbone=1e-4", "--policy.optimizer_lr=1e-4", "--policy.chunk_size=20",
            "--policy.n_action_steps=20", "--policy.use_vae=false", *extra)


def sweeps(budget: Budget) -> dict[str, dict[str, tuple[str, ...]]]:
    """{method: {configuration: lerobot-train flags}}: six configurations per method, the first each
    method's usual CPU setting; the others its pixels (32 and 48 px for every method, the side each name
    ends with) and what matters most for it. Every configuration's demos are stored at its side."""
    pad = ("--config_path=pad_metaworld_cpu.json",)  # the CPU config (package data): 32 px
    return {
        "pad": {
            "pad_32": pad,
            "pad_lr3e-4_32": (*pad, "--policy.optimizer_lr=3e-4"),
            "pad_actions8_32": (*pad, "--policy.n_action_steps=8"),
            "pad_small_32": (*pad, "--policy.model_size=small"),
            "pad_frames2_32": (*pad, "--policy.n_future_frames=2", "--policy.frame_interval=6"),
            "pad_48": (*pad, "--policy.image_size=48"),
        },
        "diffusion": {
            "dp_64": _dp(64),  # the 2026-12-22 sweep's winner, now with DDIM
            "dp_32": _dp(32),
            "dp_48": _dp(48),
            "dp_obs1_48": _dp(48, "--policy.n_obs_steps=1"),
            "dp_obs1_64": _dp(64, "--policy.n_obs_steps=1"),
            "dp_wide_64": _dp(64, "--policy.down_dims=[128,256,512]"),
        },
        "act": {
            "act_96": _act(96),  # the 2026-12-22 sweep's winner
            "act_32": _act(32),
            "act_48": _act(48),
            "act_lr3e-4_32": _act(32, "--policy.optimizer_lr=3e-4"),
            "act_wide_32": _act(32, "--policy.dim_model=512", "--policy.dim_feedforward=2048"),
            "act_ensemble_32": _act(32, "--policy.n_action_steps=1", "--policy.temporal_ensemble_coeff=0.01"),
        },
    }


def configuration_flags(method: str, config: str, budget: Budget) -> tuple[str, ...]:
    """The flags of `method`'s configuration `config` in the sweep.

    Raises:
        KeyError: no such configuration (the message lists the sweep's).
    """
    if config in (table := sweeps(budget)).get(method, {}):
        return table[method][config]
    raise KeyError(f"{method} has no configuration {config!r}; the sweep's: {', '.join(sweeps(budget)[method])}")


def pose_only_name(config: str, budget: Budget) -> str:
    """The name of PAD's configuration `config` without its image half, at its frames' side
    (`pad_pose_only_32` for the 32 px `pad_32`)."""
    return f"{POSE_ONLY}_{frame_side(config, budget)}"


def pose_only(config: str, budget: Budget) -> tuple[str, tuple[str, ...]]:
    """(name, flags) of PAD's configuration `config` without its image half: the same DiT predicting no
    future frame (it denoises the poses from the current frame, the state and the instruction), with the
    action horizon it had and at its frames' side (`pad_pose_only_32` for the 32 px `pad_32`)."""
    flags = configuration_flags("pad", config, budget)
    settings = {}
    for flag in flags:  # the packaged config's frames and spacing, then the configuration's own
        name, _, value = flag.partition("=")
        if name == "--config_path":
            settings |= json.loads((CONFIGS_DIR / value).read_text())["policy"]
        elif name.startswith("--policy."):
            settings[name.removeprefix("--policy.")] = value
    horizon = settings.get("action_horizon") or int(settings["n_future_frames"]) * int(settings["frame_interval"])
    return pose_only_name(config, budget), (*flags, "--policy.n_future_frames=0", f"--policy.action_horizon={horizon}")


@dataclass(frozen=True)
class TrainingRun:
    """One lerobot-pad-train run of the protocol. The sweep's and the held-out runs set the first four
    fields; an experiment built on them (lerobot_pad_lab.few_demo) also sets the others."""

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

    def frames(self, budget: Budget) -> int:
        """The side of the camera frames this run trains and is evaluated on."""
        return frame_side(self.config, budget)

    def dataset_name_for(self, budget: Budget) -> str:
        """Its dataset's folder: `dataset`, else the split's demos stored at its side (the budget's side:
        the split's name alone)."""
        return self.dataset or split_folder(self.split, self.frames(budget), budget)


def split_folder(split: Split, side: int, budget: Budget) -> str:
    """The data root's folder of the split's demos stored at `side` pixels."""
    return split.name if side == budget.image_size else f"{split.name}_{side}"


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
    (lerobot_pad_lab.cpu_speed)."""
    flags = list(run.flags if run.flags is not None else configuration_flags(run.method, run.config, budget))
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
    # PAD's latents of the frames, built by the run itself inside its budget (never another run's)
    cache = [f"--policy.latent_cache={latent_cache_dir(output_dir)}"] if run.method == "pad" else []
    folder = run.dataset_name_for(budget)
    return [*flags, *cache, f"--dataset.repo_id={dataset_repo_id(folder)}",
            f"--dataset.root={data_root / folder}",
            f"--batch_size={budget.batch_size}", f"--num_workers={budget.num_workers}", f"--seed={run.seed}",
            "--steps=100000000", "--dataset.use_imagenet_stats=false", "--policy.device=cpu",
            "--policy.push_to_hub=false", "--log_freq=100", f"--output_dir={output_dir}",
            f"{RESUME_FLAG}={budget.resume_cpu_minutes:g}", *before,
            f"{MARKS_FLAG}={','.join(f'{m:g}' for m in run_marks(run, budget))}",
            f"{SPEED_FLAG}={cpu_speed:g}"]


def latent_cache_dir(output_dir: Path) -> Path:
    """The latent cache of the PAD run training into `output_dir`: beside it, its own (a fresh start
    empties it), so that no run reads latents another run paid for."""
    return output_dir.with_name(f"{output_dir.name}.latents")


def rotated(items: Sequence, by: int) -> list:
    """`items` starting at its `by`-th (modulo its length): the order of the methods for the `by`-th seed."""
    return [items[(i + by) % len(items)] for i in range(len(items))]


def tuning_runs(budget: Budget) -> list[TrainingRun]:
    """Every configuration of every method on the tuning split, seed-major; within a seed the methods
    interleave, in an order that rotates from seed to seed."""
    table = sweeps(budget)
    runs = []
    for i, seed in enumerate(TUNING.train_seeds):
        configs = [[(m, c) for c in table[m]] for m in rotated(METHODS, i)]
        runs += [TrainingRun(TUNING, m, c, seed) for row in zip(*configs, strict=True) for m, c in row]
    return runs


def heldout_runs(winners: dict[str, str], budget: Budget | None = None) -> list[TrainingRun]:
    """Each method's winning configuration on the held-out split, and PAD's without its image half
    (`pose_only`, as configuration `pad_pose_only`), every training seed, seed-major (every run of the first
    seed first); the methods' order rotates from seed to seed, so that none always trains beside the others'
    evaluations."""
    name, flags = pose_only(winners["pad"], budget or Budget())
    runs = []
    for i, seed in enumerate(HELDOUT.train_seeds):
        for entry in rotated([*METHODS, POSE_ONLY], i):
            runs.append(TrainingRun(HELDOUT, "pad", name, seed, flags=flags) if entry == POSE_ONLY
                        else TrainingRun(HELDOUT, entry, winners[entry], seed))
    return runs
