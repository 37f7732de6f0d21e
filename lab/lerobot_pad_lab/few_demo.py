"""The few-demo experiment (issue 25), declared as data before it runs (docs/results.md, "Few demos plus
action-free video" repeats it): does action-free video help PAD when a task has only a few robot demos,
and does PAD then beat the diffusion policy and ACT trained on the same demos?

It runs on the fair comparison's held-out tasks, after its sweep, with each method's winning configuration
(lerobot_pad_lab.protocol): no setting is tuned on these tasks. Every run gets the fair
comparison's budget (batch, one data worker, one core, CPU-time checkpoints in reference minutes) and is
evaluated with the held-out lerobot-eval seed, so its episodes are the ones the 20-demo held-out runs face.

- Robot demos: the first `ROBOT_DEMOS_PER_TASK` of each held-out task's 20 demos, collected again into a
  dataset of their own (`ROBOT`: the collector seeds each demo by task and slot, so these are the same
  demos, and the robot runs need no `--dataset.episodes`, which LeRobot 0.4.4's episode-aware sampler,
  the diffusion policy's, does not index correctly).
- Video, taken action-free: the held-out tasks' other demos and every tuning task's demos, mixed with the
  robot demos at `ROBOT_FRACTION` of the frames (lerobot-pad-mix-datasets, the authors' 70:30).
- Runs (each with training seeds 1, 2, 3), checkpoints at 10, 20 and 40 CPU-minutes:
  - pad_robot, dp_robot, act_robot: each method's winner on the robot demos alone;
  - pad_cotrain: PAD's winner on the mixture, shared noise levels; pad_cotrain_independent: the same with
    independent levels;
  - pad_pretrain_adapt: PAD's winner on the video alone for `PRETRAIN_MINUTES`, then that checkpoint
    fine-tuned on the robot demos, its CPU minutes counted from the pretraining's start (checkpoints at 20
    and 40 in total).
- Measured: lerobot-eval success at `ENV_EVAL_MARKS` (10 episodes per task), and the offline figures of
  every checkpoint (lerobot-pad-evaluate-dataset on `TEST_DEMOS_PER_TASK` new demos per task, collector
  seed `TEST_SEED`): first action and chunk over the mean action; for PAD also its imagined and
  forward-dynamics frames over copying the current frame, and its inverse-dynamics actions.
"""

from __future__ import annotations

from pathlib import Path

from lerobot_pad_lab.protocol import HELDOUT, Budget, Split, TrainingRun, configuration_flags, dataset_repo_id

FEW_DEMO = Split("few_demo", HELDOUT.tasks, eval_seed=HELDOUT.eval_seed, train_seeds=(1, 2, 3),
                 scene=HELDOUT.scene)
ROBOT_DEMOS_PER_TASK = 3
ROBOT_FRACTION = 0.7
# the mixer repeats the robot demos to keep the fraction with more video: the 12 demos (670 frames) take 28
# repeats for all 8,017 video frames; at the mixer's default of 10 it would take 2,874 of them
MAX_ROBOT_REPEATS = 30
ROBOT = "few_demo_robot"  # the robot demos' folder in the benchmark's data root
MIXTURE = "few_demo_mix"  # the co-training dataset's folder
TEST = "few_demo_test"  # the offline figures' demos
TUNING_VIDEO = "few_demo_tuning_video"  # the tuning split's demos again, rendered in the experiment's scene
TEST_DEMOS_PER_TASK, TEST_SEED = 3, 777
MARKS = (10.0, 20.0, 40.0)
ENV_EVAL_MARKS = (40.0,)
PRETRAIN_MINUTES = 10.0
# (method, run) of the tables, in their order (pad_video, a pretraining, has offline figures only)
REPORTED = (("pad", "pad_robot"), ("diffusion", "dp_robot"), ("act", "act_robot"), ("pad", "pad_cotrain"),
            ("pad", "pad_video"), ("pad", "pad_pretrain_adapt"), ("pad", "pad_cotrain_independent"))
# (run, against) of the paired differences: what the video changes in PAD, and PAD against the baselines on
# the same robot demos
DIFFERENCES = (("pad_cotrain", "pad_robot"), ("pad_cotrain_independent", "pad_robot"), ("pad_pretrain_adapt", "pad_robot"),
               ("pad_cotrain_independent", "pad_cotrain"), ("pad_robot", "act_robot"), ("pad_robot", "dp_robot"),
               ("pad_cotrain", "act_robot"), ("pad_cotrain", "dp_robot"))


def few_demo_runs(winners: dict[str, str], budget: Budget) -> list[TrainingRun]:
    """The experiment's runs for the sweep's `winners` ({method: configuration}), seed-major (every run of
    the first seed first), each pretraining before the run that adapts it."""
    pad, dp, act = (configuration_flags(m, winners[m], budget) for m in ("pad", "diffusion", "act"))
    robot = {"dataset": ROBOT, "marks": MARKS, "eval_marks": ENV_EVAL_MARKS, "offline": True}
    runs = []
    for seed in FEW_DEMO.train_seeds:
        video = TrainingRun(FEW_DEMO, "pad", "pad_video", seed, flags=pad, dataset=MIXTURE, video_only=True,
                            marks=(PRETRAIN_MINUTES,), eval_marks=(), offline=True)
        runs += [
            TrainingRun(FEW_DEMO, "pad", "pad_robot", seed, flags=pad, **robot),
            TrainingRun(FEW_DEMO, "diffusion", "dp_robot", seed, flags=dp, **robot),
            TrainingRun(FEW_DEMO, "act", "act_robot", seed, flags=act, **{**robot, "offline": False}),
            TrainingRun(FEW_DEMO, "pad", "pad_cotrain", seed, flags=pad, dataset=MIXTURE, marks=MARKS,
                        eval_marks=ENV_EVAL_MARKS, offline=True),
            video,
            TrainingRun(FEW_DEMO, "pad", "pad_pretrain_adapt", seed, flags=pad, start=video,
                        **{**robot, "marks": tuple(m for m in MARKS if m > PRETRAIN_MINUTES)}),
            TrainingRun(FEW_DEMO, "pad", "pad_cotrain_independent", seed,
                        flags=(*pad, "--policy.noise_levels=independent"), dataset=MIXTURE, marks=MARKS,
                        eval_marks=ENV_EVAL_MARKS, offline=True),
        ]
    return runs


def mix_command(script: str, data_root: Path) -> list[str]:
    """lerobot-pad-mix-datasets writing the co-training mixture: the robot demos, and as video the
    fair comparison's other demos of the held-out tasks and all of the tuning tasks'."""
    heldout, tuning = data_root / HELDOUT.name, data_root / TUNING_VIDEO
    return [script, "--robot", f"{data_root / ROBOT}={dataset_repo_id(ROBOT)}",
            "--video", f"{heldout}={HELDOUT.repo_id}", "--video_skip_episodes_per_task", str(ROBOT_DEMOS_PER_TASK),
            "--video", f"{tuning}={dataset_repo_id(TUNING_VIDEO)}", "--video_skip_episodes_per_task", "0",
            "--robot_fraction", f"{ROBOT_FRACTION:g}", "--max_robot_repeats", str(MAX_ROBOT_REPEATS),
            "--dataset.root", str(data_root / MIXTURE),
            "--dataset.repo_id", dataset_repo_id(MIXTURE), "--no_progress"]
