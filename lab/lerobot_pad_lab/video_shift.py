"""The shift experiment (issue 44), declared as data before it runs (docs/experiments/video_shift.md): robot
demos recorded in one domain (the source scene), action-free video of the same tasks in another (a target
scene), every policy evaluated in the target. Does the target's video make PAD pay where the robot demos
cannot answer?

It runs on the comparison's held-out tasks and evaluation seed, at each method's winner of the comparison
(lerobot_pad_lab.protocol, `docs/results/comparison/winners.json`): nothing is tuned on these tasks.

- Domains: the source `SOURCE_SCENE` and the targets of `TARGETS`, each a scene of lerobot_pad.metaworld.scene
  (the same seed, the same episode in every scene), each target a split whose name contains "shift".
- Data, per frame side: `ROBOT_DEMOS_PER_TASK` robot demos per task in the source (collector seed
  `ROBOT_SEED`: the few-demo experiment's demos); `VIDEO_DEMOS_PER_TASK` demos per task of each target,
  taken action-free (collector seed `VIDEO_SEED`); the same robot demos rendered in each target, for the
  ceiling runs; `TEST_DEMOS_PER_TASK` test demos per task in every domain (seed `TEST_SEED`).
- Runs, 5 training seeds: pad_robot, act_robot, dp_robot on the source demos, trained once per seed and
  evaluated in the source and every target; per target, pad_cotrain (source robot + target video at
  `ROBOT_FRACTION` of the frames), pad_video then pad_pretrain_adapt, and pad_ceiling and act_ceiling on
  the target-domain robot demos.

Nothing here starts a run: `shift_runs` lists them for the benchmark once the winners exist.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from lerobot_pad.metaworld.scene import SCENES
from lerobot_pad_lab.protocol import HELDOUT, Budget, Split, TrainingRun, configuration_flags, frame_side

SOURCE_SCENE = "fast"
TRAIN_SEEDS = (1, 2, 3, 4, 5)
SOURCE = Split("shift_source", HELDOUT.tasks, eval_seed=HELDOUT.eval_seed, train_seeds=TRAIN_SEEDS,
               scene=SOURCE_SCENE)
# The target domains in the order they run; the goal is judged in GOAL_SPLIT alone.
TARGETS = (
    Split("shift_colors", HELDOUT.tasks, eval_seed=HELDOUT.eval_seed, train_seeds=TRAIN_SEEDS, scene="fast_recolored"),
    Split("shift_render", HELDOUT.tasks, eval_seed=HELDOUT.eval_seed, train_seeds=TRAIN_SEEDS, scene="default"),
    Split("shift_camera", HELDOUT.tasks, eval_seed=HELDOUT.eval_seed, train_seeds=TRAIN_SEEDS,
          scene="fast_moved_camera"),
)
SHIFT_SPLITS = {split.name: split for split in (SOURCE, *TARGETS)}
GOAL_SPLIT = "shift_colors"
GOAL_RATIO, GOAL_P = 1.5, 0.05  # co-trained PAD >= 1.5x the best robot-only run, permutation p < 0.05

ROBOT_DEMOS_PER_TASK, ROBOT_SEED = 3, 0
VIDEO_DEMOS_PER_TASK, VIDEO_SEED = 20, 1
TEST_DEMOS_PER_TASK, TEST_SEED = 3, 777
ROBOT_FRACTION = 0.7  # of the co-training mixture's frames (the authors' 70:30)
MAX_ROBOT_REPEATS = 30  # the 12 robot demos repeated to keep the fraction against 80 video demos
MARKS = (10.0, 20.0, 40.0)
ENV_EVAL_MARKS = (40.0,)
PRETRAIN_MINUTES = 10.0
ROBOT_ONLY = ("pad_robot", "act_robot", "dp_robot")  # the best of them, per target, is the goal's reference
# The data of one frame side: {kind: (demos per task, collector seed)}; "robot" is in the source scene, the
# others in a domain's ("test" in every domain, the source's too).
DATA = {"robot": (ROBOT_DEMOS_PER_TASK, ROBOT_SEED), "video": (VIDEO_DEMOS_PER_TASK, VIDEO_SEED),
        "ceiling": (ROBOT_DEMOS_PER_TASK, ROBOT_SEED), "test": (TEST_DEMOS_PER_TASK, TEST_SEED)}


@dataclass(frozen=True)
class ShiftRun:
    """One training run of the experiment: the protocol's run, the side of the frames it trains and is
    evaluated on (its winner's), and the splits it is evaluated in (its domain, or for a robot-only run the
    source and every target)."""

    run: TrainingRun
    side: int
    evaluated_in: tuple[Split, ...]


def data_folder(kind: str, split: Split, side: int) -> str:
    """The folder, in the benchmark's data root, of the `kind` data ("robot", "video", "ceiling", "test",
    "mix") of `split`'s domain at frame side `side` (the robot demos are the source's whatever `split`)."""
    if kind not in (*DATA, "mix"):
        raise ValueError(f"unknown data {kind!r}; one of {', '.join((*DATA, 'mix'))}")
    domain = SOURCE.name if kind == "robot" else split.name
    return f"{domain}_{kind}_{side}"


def collect_flags(kind: str, split: Split, side: int) -> list[str]:
    """lerobot-pad-collect-metaworld's flags for the `kind` data of `split`'s domain at side `side`."""
    if kind not in DATA:
        raise ValueError(f"{kind!r} is not collected; one of {', '.join(DATA)}")
    per_task, seed = DATA[kind]
    scene = SOURCE_SCENE if kind == "robot" else split.scene
    return ["--tasks", ",".join(split.tasks), "--episodes_per_task", str(per_task), "--seed", str(seed),
            "--scene", scene, "--image_size", str(side)]


def winners_sides(winners: dict[str, str], budget: Budget) -> dict[str, int]:
    """{method: the side of the frames its winner reads}."""
    return {method: frame_side(config, budget) for method, config in winners.items()}


def shift_runs(winners: dict[str, str], budget: Budget, targets: tuple[Split, ...] = TARGETS) -> list[ShiftRun]:
    """The experiment's runs for the comparison's `winners` ({method: configuration}), seed-major (every run
    of the first seed first), the robot-only runs of a seed before its targets' runs, each pretraining
    before the run that adapts it.

    Raises:
        KeyError: `winners` lacks a method (the comparison has not chosen it yet) or names a configuration
            the sweep does not have.
    """
    missing = [m for m in ("pad", "diffusion", "act") if m not in winners]
    if missing:
        raise KeyError(f"no winner yet for {', '.join(missing)}: the shift runs wait for the comparison's "
                       "winners (docs/results/comparison/winners.json)")
    unknown = [split.scene for split in targets if split.scene not in SCENES]
    if unknown:
        raise ValueError(f"unknown target scenes {unknown}; lerobot_pad.metaworld.scene has {', '.join(SCENES)}")
    flags = {m: configuration_flags(m, winners[m], budget) for m in ("pad", "diffusion", "act")}
    side = winners_sides(winners, budget)
    marks = {"marks": MARKS, "eval_marks": ENV_EVAL_MARKS}
    runs: list[ShiftRun] = []
    for seed in TRAIN_SEEDS:
        everywhere = (SOURCE, *targets)
        for config, method in zip(ROBOT_ONLY, ("pad", "act", "diffusion"), strict=True):
            run = TrainingRun(SOURCE, method, config, seed, flags=flags[method],
                              dataset=data_folder("robot", SOURCE, side[method]), offline=method != "act", **marks)
            runs.append(ShiftRun(run, side[method], everywhere))
        for split in targets:
            pad = side["pad"]
            video = TrainingRun(split, "pad", "pad_video", seed, flags=flags["pad"],
                                dataset=data_folder("mix", split, pad), video_only=True, marks=(PRETRAIN_MINUTES,),
                                eval_marks=(), offline=True)
            runs += [
                ShiftRun(TrainingRun(split, "pad", "pad_cotrain", seed, flags=flags["pad"],
                                     dataset=data_folder("mix", split, pad), offline=True, **marks), pad, (split,)),
                ShiftRun(video, pad, ()),
                ShiftRun(TrainingRun(split, "pad", "pad_pretrain_adapt", seed, flags=flags["pad"], start=video,
                                     dataset=data_folder("robot", split, pad), offline=True,
                                     marks=tuple(m for m in MARKS if m > PRETRAIN_MINUTES),
                                     eval_marks=ENV_EVAL_MARKS), pad, (split,)),
                ShiftRun(TrainingRun(split, "pad", "pad_ceiling", seed, flags=flags["pad"],
                                     dataset=data_folder("ceiling", split, pad), offline=True, **marks), pad, (split,)),
                ShiftRun(TrainingRun(split, "act", "act_ceiling", seed, flags=flags["act"],
                                     dataset=data_folder("ceiling", split, side["act"]), **marks), side["act"],
                         (split,)),
            ]
    return runs


def mix_flags(split: Split, side: int, data_root: Path) -> list[str]:
    """lerobot-pad-mix-datasets' flags for `split`'s co-training mixture at side `side`: the source robot
    demos and, taken action-free, all of the target's video, in another scene on purpose (the mixer refuses
    two scenes otherwise); the mixture records the target's scene and the robot demos' beside it."""
    from lerobot_pad_lab.protocol import dataset_repo_id

    robot, video, mix = (data_folder(kind, split, side) for kind in ("robot", "video", "mix"))
    return ["--robot", f"{data_root / robot}={dataset_repo_id(robot)}",
            "--video", f"{data_root / video}={dataset_repo_id(video)}", "--video_skip_episodes_per_task", "0",
            "--robot_fraction", f"{ROBOT_FRACTION:g}", "--max_robot_repeats", str(MAX_ROBOT_REPEATS),
            "--video_in_another_scene", "--dataset.root", str(data_root / mix),
            "--dataset.repo_id", dataset_repo_id(mix), "--no_progress"]
