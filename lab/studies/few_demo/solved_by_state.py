"""Which held-out episodes each few-demo run solves, beside where each episode starts.

For every held-out task it prints one markdown table: each lerobot-eval episode's initial object and goal
positions (the coordinates that vary between the task's episodes), its distance to the nearest of the 3
robot demos and to the nearest of all 20 demos (the other 17 are the co-training's video), and how many
training seeds of each run solved it at `--mark` CPU-minutes, with the 20-demo held-out PAD run last.

    python lab/studies/few_demo/solved_by_state.py --data_root /work/exp/fair/data --mark 40 \
        [--results_dir docs/results/fair --results_dir docs/results/few_demo_black_demos]

The demos are read from the benchmark's data root (`lerobot-pad-benchmark --stages fewdemo` collects them,
the same demos on every machine); the episodes from the episodes.csv of each results folder, pooled (the
withdrawn seeds of docs/results/few_demo_black_demos count beside the seeds of docs/results/fair).
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict
from pathlib import Path

import numpy as np
import pandas as pd

from lerobot_pad.metaworld.tasks import task_instruction
from lerobot_pad_lab.results import read_results

# observation.environment_state is Meta-World's 39-dim observation (this step's 18, the last step's 18, the
# goal's 3); lerobot-eval logs an episode's initial state as this step's 18 and the goal's 3
_STATE_OF_OBSERVATION = np.r_[0:18, 36:39]
_OBJECT_AND_GOAL = np.r_[4:7, 18:21]  # the object's position and the goal's in that initial state
RUNS = ("pad_robot", "pad_cotrain", "pad_cotrain_independent", "pad_pretrain_adapt", "act_robot", "dp_robot")


def demo_starts(root: Path) -> dict[str, np.ndarray]:
    """{task instruction: (demos, 6) initial object and goal positions} of the dataset at `root`."""
    files = sorted((root / "data").glob("chunk-*/file-*.parquet"))
    if not files:
        raise SystemExit(f"no parquet files under {root / 'data'}: is {root} a LeRobot dataset?")
    frames = pd.concat([pd.read_parquet(f, columns=["observation.environment_state", "frame_index", "task_index"])
                        for f in files])
    names = {int(index): text for text, index in pd.read_parquet(root / "meta" / "tasks.parquet")["task_index"].items()}
    starts: dict[str, list] = defaultdict(list)
    for _, row in frames[frames.frame_index == 0].iterrows():
        state = np.asarray(row["observation.environment_state"])[_STATE_OF_OBSERVATION]
        starts[names[int(row["task_index"])]].append(state[_OBJECT_AND_GOAL])
    return {text: np.stack(found) for text, found in starts.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--results_dir", type=Path, action="append",
                        help="a folder of episodes.csv (repeatable; default docs/results/fair)")
    parser.add_argument("--data_root", type=Path, required=True, help="the benchmark's <output_dir>/data")
    parser.add_argument("--mark", type=float, default=40.0, help="the checkpoints' CPU-minutes")
    args = parser.parse_args()
    robot, every = demo_starts(args.data_root / "few_demo_robot"), demo_starts(args.data_root / "heldout")
    solved: dict[tuple[str, int], dict[str, list[int]]] = defaultdict(lambda: defaultdict(list))
    starts: dict[tuple[str, int], np.ndarray] = {}
    found = [row for folder in args.results_dir or [Path("docs/results/fair")] for row in read_results(folder)[0]]
    identity = ("split", "method", "config", "seed", "mark_minutes", "step", "task", "episode")  # step: which training
    rows = list({tuple(row.get(k) for k in identity): row for row in found}.values())  # an episode in two folders counts once
    for row in rows:
        if float(row["mark_minutes"]) != args.mark or not (row["split"] == "few_demo" or
                                                           (row["split"] == "heldout" and row["method"] == "pad")):
            continue
        key = (row["task"], int(row["episode"]))
        starts[key] = np.asarray(json.loads(row["initial_state"]))[_OBJECT_AND_GOAL]
        solved[key]["pad_20_demos" if row["split"] == "heldout" else row["config"]].append(int(row["success"]))
    for task in sorted({task for task, _ in starts}):
        text = task_instruction(task, "env")  # the collector records the env's description
        episodes = sorted(e for t, e in starts if t == task)
        positions = np.stack([starts[task, e] for e in episodes])
        varying = np.flatnonzero(np.ptp(positions, axis=0) > 1e-3)
        names = [("object", "goal")[i // 3] + " " + "xyz"[i % 3] for i in varying]
        print(f"\n{task}: robot demos at " + "; ".join(
            ", ".join(f"{v:+.3f}" for v in demo[varying]) for demo in robot[text]) + f" ({', '.join(names)})\n")
        runs = [*RUNS, "pad_20_demos"]
        print("| episode | " + " | ".join(names) + " | to robot demo | to any demo | " + " | ".join(runs) + " |")
        print("|---:|" + "---:|" * (len(names) + 2 + len(runs)))
        for episode in episodes:
            at = starts[task, episode]
            near = [np.linalg.norm(demos - at, axis=1).min() for demos in (robot[text], every[text])]
            cells = [f"{sum(solved[task, episode][r])}/{len(solved[task, episode][r])}" if solved[task, episode][r]
                     else "-" for r in runs]
            print(f"| {episode} | " + " | ".join(f"{at[i]:+.3f}" for i in varying)
                  + f" | {near[0]:.3f} | {near[1]:.3f} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
