"""Evaluate policies on a Meta-World task suite with lerobot-eval and write the per-task success table
(Markdown and CSV, like the paper's appendix table) and a bar chart.

Run lerobot-eval on a checkpoint and tabulate it (flags it does not know go to lerobot-eval). It runs as
lerobot-pad-eval: LeRobot's lerobot-eval, the same episodes and rewards, without the videos of the first
10 episodes that cost as much as the env steps (`--max_episodes_rendered=N` renders N):

    lerobot-pad-eval-suite run --policy.path=outputs/train/pad/checkpoints/last/pretrained_model \\
        --tasks button-press-topdown-v3,drawer-close-v3 --eval.n_episodes 10 --output_dir outputs/eval/pad

Put several evaluations side by side (each a lerobot-eval output folder holding eval_info.json):

    lerobot-pad-eval-suite table --results PAD=outputs/eval/pad Diffusion=outputs/eval/dp \\
        --output_dir outputs/eval

Writes success.md, success.csv and success.png in --output_dir.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from lerobot_pad.cli.flags import refuse_renamed
from lerobot_pad.evaluation.suite import per_task_success, run_lerobot_eval, write_table


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="run lerobot-eval on a checkpoint, then tabulate it")
    run.add_argument("--policy.path", dest="policy_path", required=True)
    run.add_argument("--tasks", required=True, help="comma-separated Meta-World tasks or a group (easy, ...)")
    run.add_argument("--eval.n_episodes", dest="n_episodes", type=int, default=10,
                     help="episodes per task (lerobot-eval's)")
    run.add_argument("--eval.batch_size", dest="batch_size", type=int, default=1,
                     help="envs stepped together (lerobot-eval's)")
    run.add_argument("--name", default="policy", help="column name in the table")
    run.add_argument("--output_dir", type=Path, required=True)
    refuse_renamed(run, {"--n_episodes": "--eval.n_episodes", "--batch_size": "--eval.batch_size"})
    table = sub.add_parser("table", help="tabulate lerobot-eval outputs side by side")
    table.add_argument("--results", nargs="+", required=True, metavar="NAME=DIR")
    table.add_argument("--output_dir", type=Path, required=True)
    args, extra = parser.parse_known_args(argv)

    if args.command == "run":
        eval_dir = run_lerobot_eval(args.policy_path, args.tasks, args.n_episodes, args.batch_size,
                                    args.output_dir, extra)
        results = {args.name: per_task_success(eval_dir)}
    else:
        if extra:
            parser.error(f"unknown arguments {extra}")
        pairs = [r.split("=", 1) for r in args.results]
        if any(len(p) != 2 for p in pairs):
            parser.error("--results takes NAME=DIR pairs")
        results = {name: per_task_success(Path(d)) for name, d in pairs}
    for path in write_table(results, args.output_dir):
        print(f"wrote {path}")
    print((args.output_dir / "success.md").read_text())


if __name__ == "__main__":
    main()
