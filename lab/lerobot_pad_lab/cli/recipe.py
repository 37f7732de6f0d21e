"""`lerobot-pad-recipe`: the Meta-World CPU recipe. Expert demos of a few easy tasks -> PAD with its action
queue, PAD with pose targets and the controller, and LeRobot's diffusion policy of comparable size, all
trained at the same time (one thread each) for the same wall clock on the same demos, checkpointing at
the same cadence -> lerobot-eval of the last checkpoint each reached by then, on every task -> offline
figures on held-out demos -> one success table (Markdown, CSV, bar chart) and <output_dir>/recipe.json.

    lerobot-pad-recipe   # all stages; 2 cores: collect ~7 min, train 40, eval+diagnose 23 at 2 episodes/task
    lerobot-pad-recipe --stages eval,table --eval.n_episodes 10
    lerobot-pad-recipe --extra_run "cotrain=--config_path=configs/pad_metaworld_cpu.json \\
        --dataset.root=data/mixed --dataset.repo_id=local/mixed"
    lerobot-pad-recipe --extra_run "adapted=--config_path=configs/pad_metaworld_cpu.json \\
        --dataset.root=data/video --dataset.repo_id=local/video" \\
        --adapt_run "adapted=--batch_size=32 --dataset.use_imagenet_stats=false"   # then the demos

Evaluation is lerobot-eval run as lerobot-pad-eval, without videos, the env's 480x480 camera frames
resized to --image_size as the demos stored them (lerobot-pad-eval --image_size): LeRobot's env renders
its camera at every step anyway, and an episode that fails runs all 500 steps (1-2 minutes alone on 2
cores). 5 episodes per task by default; lerobot-pad-benchmark's fair comparison evaluates 10.
LeRobot saves no checkpoint when interrupted: the steps after a run's last checkpoint are lost.
A later invocation with some --stages needs the same --runs/--extra_run names (only names matter after
training: the checkpoint trained for each is read from recipe.json).
"""

from __future__ import annotations

import argparse
import dataclasses
import signal
import sys
from pathlib import Path

from lerobot_pad.cli.flags import refuse_renamed
from lerobot_pad.model.sizes import CPU_PRESETS
from lerobot_pad_lab.processes import sigterm_as_interrupt
from lerobot_pad_lab.recipe import (
    CONFIGS_DIR,
    DEFAULT_RUNS,
    DEFAULT_TASKS,
    STAGES,
    Recipe,
    RecipeError,
    Run,
    Settings,
    registered_runs,
)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="lerobot-pad-recipe", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tasks", default=DEFAULT_TASKS, help="comma-separated Meta-World v3 tasks")
    p.add_argument("--episodes_per_task", type=int, default=20, help="expert demos per task")
    p.add_argument("--minutes", type=float, default=40.0,
                   help="training wall clock, all runs at once on the machine's cores")
    p.add_argument("--preset", default="compact", choices=CPU_PRESETS,
                   help="PAD's size (--policy.model_size on configs/pad_metaworld_cpu.json): compact (the "
                   "config's, 65 tokens), tiny (257 tokens, 2.1x the cost of a step) or small")
    p.add_argument("--eval.n_episodes", dest="eval_episodes", type=int, default=5,
                   help="lerobot-eval episodes per task (at least 5)")
    p.add_argument("--eval_jobs", type=int, default=3,
                   help="evaluations at once (lerobot-eval's sync envs render on one core each)")
    p.add_argument("--eval.batch_size", dest="eval_batch_size", type=int, default=1,
                   help="envs stepped together per evaluation (lerobot-eval's --eval.batch_size); 1 runs the "
                   "episodes one after another, so an episode that succeeds ends early instead of stepping "
                   "on until the batch's slowest episode is done")
    p.add_argument("--image_size", type=int, default=64,
                   help="stored camera resolution (the CPU presets see 32 px; each stored frame is decoded "
                   "again for every delta timestamp)")
    p.add_argument("--output_dir", type=Path, default=Path("outputs/metaworld_cpu"))
    p.add_argument("--stages", default=",".join(STAGES), help=f"comma-separated, among {','.join(STAGES)}")
    p.add_argument("--runs", default=",".join(DEFAULT_RUNS), help="registered runs to train and evaluate")
    p.add_argument("--extra_run", action="append", default=[], metavar="NAME=ARGS",
                   help="one more run: a lerobot-train argument string (shell-quoted); its --dataset.root/"
                   "--dataset.repo_id replace the recipe's demos. Repeatable.")
    p.add_argument("--adapt_run", action="append", default=[], metavar="NAME=ARGS",
                   help="make run NAME two-staged (pretrain, then adapt, as the paper): its own arguments train "
                   "for --pretrain_fraction of the minutes, then lerobot-train --policy.path=<its last "
                   "checkpoint> with ARGS (shell-quoted; --dataset.root/--dataset.repo_id name the data) for "
                   "the rest. Repeatable.")
    p.add_argument("--pretrain_fraction", type=float, default=0.5,
                   help="share of --minutes the first stage of an --adapt_run gets")
    p.add_argument("--save_freq", type=int, default=100,
                   help="checkpoint cadence in steps, the same for every run")
    p.add_argument("--dataset.root", dest="dataset_root", type=Path, default=None,
                   help="the demos (default: <output_dir>/data)")
    p.add_argument("--dataset.repo_id", dest="repo_id", default="local/metaworld_cpu",
                   help="the demos' repo id (the held-out demos: <repo_id>_heldout in <output_dir>/heldout)")
    p.add_argument("--configs_dir", type=Path, default=CONFIGS_DIR)
    p.add_argument("--bin_dir", type=Path, default=Path(sys.executable).parent,
                   help="where lerobot-train and this project's console scripts are")
    refuse_renamed(p, {"--dataset_root": "--dataset.root", "--repo_id": "--dataset.repo_id",
                       "--eval_episodes": "--eval.n_episodes", "--eval_batch_size": "--eval.batch_size"})
    return p


def parse_args(argv: list[str] | None = None) -> tuple[Settings, list[Run], list[str]]:
    """(settings, runs, stages) from the command line; argparse errors name the bad flag."""
    parser = _parser()
    args = parser.parse_args(argv)
    stages = [s for s in args.stages.replace(" ", ",").split(",") if s]
    if unknown := [s for s in stages if s not in STAGES]:
        parser.error(f"--stages: unknown {unknown}; choose among {','.join(STAGES)}")
    if args.eval_episodes < 5:
        print(f"note: --eval.n_episodes {args.eval_episodes} is below the fair protocol's 5 per task",
              file=sys.stderr)
    batch_ok = 1 <= args.eval_batch_size <= args.eval_episodes
    if args.eval_jobs < 1 or args.minutes <= 0 or args.save_freq < 1 or not batch_ok:
        parser.error("--eval_jobs and --save_freq must be >= 1, --minutes > 0, and --eval.batch_size between 1 "
                     "and --eval.n_episodes")
    settings = Settings(
        tasks=args.tasks, episodes_per_task=args.episodes_per_task, minutes=args.minutes, preset=args.preset,
        eval_episodes=args.eval_episodes, eval_jobs=args.eval_jobs, eval_batch_size=args.eval_batch_size,
        image_size=args.image_size,
        output_dir=args.output_dir, save_freq=args.save_freq, dataset_root=args.dataset_root,
        repo_id=args.repo_id, configs_dir=args.configs_dir, bin_dir=args.bin_dir,
    )
    registered = registered_runs(args.preset, args.image_size, args.configs_dir)
    names = [n for n in args.runs.split(",") if n]
    if unknown := [n for n in names if n not in registered]:
        parser.error(f"--runs: unknown {unknown}; registered: {','.join(registered)} "
                     "(add others with --extra_run)")
    runs = [registered[n] for n in names]
    for spec in args.extra_run:
        try:
            run = Run.parse(spec)
        except ValueError as err:
            parser.error(str(err))
        if run.name in {r.name for r in runs} | set(registered):
            parser.error(f"--extra_run {run.name}: that name is taken; pick another")
        runs.append(run)
    if not 0 < args.pretrain_fraction < 1:
        parser.error("--pretrain_fraction must be between 0 and 1")
    for spec in args.adapt_run:
        try:
            second = Run.parse(spec)
        except ValueError as err:
            parser.error(str(err))
        index = next((i for i, r in enumerate(runs) if r.name == second.name), None)
        if index is None:
            parser.error(f"--adapt_run {second.name}: no run of that name (give it with --runs or --extra_run)")
        runs[index] = dataclasses.replace(runs[index], adapt=second, pretrain_fraction=args.pretrain_fraction)
    if not runs:
        parser.error("no runs: give --runs and/or --extra_run")
    return settings, runs, stages


def main(argv: list[str] | None = None) -> int:
    settings, runs, stages = parse_args(argv)
    previous = signal.signal(signal.SIGTERM, sigterm_as_interrupt)
    try:
        return Recipe(settings, runs).run_stages(stages)
    except RecipeError as err:
        print(f"lerobot-pad-recipe: {err}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("\nlerobot-pad-recipe: interrupted; every child was stopped", file=sys.stderr)
        return 130
    finally:
        signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":
    sys.exit(main())
