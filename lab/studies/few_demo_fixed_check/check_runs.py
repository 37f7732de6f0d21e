"""Some of the few-demo experiment's runs of one training seed, as a check outside the experiment: the
benchmark's own jobs (the data they train on, their training, their lerobot-eval jobs; no offline
figures), on one core, then their per-episode rows as CSV. The rows are not the benchmark's: they go to
`--rows`, never into docs/results/fair.

    PYTHONPATH=<a worktree of the code> python lab/studies/few_demo_fixed_check/check_runs.py \
        --output_dir /work/exp/fixcheck --core 0 --seed 1 --runs pad_robot,act_robot \
        --rows docs/results/few_demo_fixed_check/episodes.csv
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path

from lerobot_pad_lab import few_demo
from lerobot_pad_lab.cli.comparison import few_demo_data, machine_speed
from lerobot_pad_lab.jobs import Layout, collect_job, eval_jobs, run_jobs, train_job, with_their_data
from lerobot_pad_lab.protocol import HELDOUT, Budget
from lerobot_pad_lab.recipe import CONFIGS_DIR

COLUMNS = ("run", "seed", "mark_minutes", "step", "cpu_s", "cpu_speed", "task", "episode", "success", "steps",
           "initial_state")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--output_dir", type=Path, required=True)
    parser.add_argument("--core", type=int, default=0)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--runs", default="pad_robot", help="comma-separated few-demo runs (few_demo.REPORTED)")
    parser.add_argument("--winners", type=Path, default=Path("docs/results/fair/winners.json"))
    parser.add_argument("--rows", type=Path, required=True, help="the CSV of the evaluated episodes")
    args = parser.parse_args()
    winners = {m: w["config"] for m, w in json.loads(args.winners.read_text()).items()}
    budget = Budget()
    layout = Layout(args.output_dir, CONFIGS_DIR, Path(sys.executable).parent, budget,
                    machine_speed(args.output_dir, None))
    names = args.runs.split(",")
    runs = [r for r in few_demo.few_demo_runs(winners, budget) if r.seed == args.seed and r.config in names]
    if {r.config for r in runs} != set(names) or any(r.start is not None for r in runs):
        parser.error(f"--runs: choose among the runs trained from scratch, {[c for _, c in few_demo.REPORTED]}")
    jobs = [job for run in runs for job in (train_job(layout, run), *eval_jobs(layout, run))]
    jobs = with_their_data([collect_job(layout, HELDOUT), *few_demo_data(layout)], jobs)
    codes = run_jobs(jobs, [args.core])
    with args.rows.open("w", newline="") as f:
        writer = csv.DictWriter(f, COLUMNS)
        writer.writeheader()
        for run in runs:
            for episodes in sorted((layout.output_dir / "eval").glob(f"*/{run.name}/cpu*min/*/episodes.jsonl")):
                mark = float(episodes.parent.parent.name.removeprefix("cpu").removesuffix("min"))
                checkpoint = json.loads((episodes.parent / "checkpoint.json").read_text())
                for line in episodes.read_text().splitlines():
                    row = json.loads(line)
                    writer.writerow({"run": run.config, "seed": run.seed, "mark_minutes": mark,
                                     "step": checkpoint["step"], "cpu_s": checkpoint["cpu_s"],
                                     "cpu_speed": layout.cpu_speed, "task": row["task"], "episode": row["episode"],
                                     "success": int(row["success"]), "steps": row["steps"],
                                     "initial_state": json.dumps(row["initial_state"])})
    print(f"wrote {args.rows}")
    return 1 if any(codes.values()) else 0


if __name__ == "__main__":
    raise SystemExit(main())
