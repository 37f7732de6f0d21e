"""The resolution pilot's table: each run's offline figures per checkpoint, beside the experiment's 32 px run.

    python lab/studies/few_demo_resolution/table.py docs/results/few_demo_resolution

reads <folder>/<run>/cpu_time.json and <folder>/<run>/offline_<step>.json (lerobot-pad-evaluate-dataset
--modes --json) for each run folder, and the 32 px reference (`pad_robot`, seed 3) from
docs/results/fair/offline.csv.
"""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

FAIR_OFFLINE = Path(__file__).resolve().parents[1] / "fair" / "offline.csv"
HEAD = ("| frames | CPU-min | steps | first action / mean | inverse dynamics first / mean | gap | chunk / mean "
        "| frames k=1/2/3 / copy | forward dynamics / copy |\n|---|---:|---:|---:|---:|---:|---:|---|---|")


def ratios(values) -> str:
    return " / ".join(f"{v:.2f}" for v in values)


def row(label: str, mark: float, step: int, figures: dict) -> str:
    """One checkpoint's line from its offline figures (the keys of lerobot-pad-evaluate-dataset --json)."""
    first, inverse = figures["action_first_ratio"], figures["inverse_dynamics_action_first_ratio"]
    return (f"| {label} | {mark:g} | {step} | {first:.3f} | {inverse:.3f} | {first - inverse:+.3f} "
            f"| {figures['action_chunk_ratio']:.3f} | {ratios(figures['image_ratio'])} "
            f"| {ratios(figures['forward_dynamics_image_ratio'])} |")


def reference_rows() -> list[str]:
    """The experiment's 32 px run, from the rows offline.csv keeps (ratios k=1..K joined by "/")."""
    rows = []
    with FAIR_OFFLINE.open(newline="") as f:
        for r in csv.DictReader(f):
            if (r["split"], r["config"], r["seed"]) == ("few_demo", "pad_robot", "3"):
                figures = {k: [float(v) for v in r[k].split("/")] if "image" in k else float(r[k])
                           for k in ("action_first_ratio", "inverse_dynamics_action_first_ratio",
                                     "action_chunk_ratio", "image_ratio", "forward_dynamics_image_ratio")}
                rows.append(row("32 px (the experiment's)", float(r["mark_minutes"]), int(r["step"]), figures))
    return rows


def run_rows(folder: Path) -> list[str]:
    """The pilot's runs, from each checkpoint's offline JSON."""
    rows = []
    for run in sorted(p for p in folder.iterdir() if (p / "cpu_time.json").exists()):
        for mark in json.loads((run / "cpu_time.json").read_text())["checkpoints"]:
            path = run / f"offline_{mark['step']:09d}.json"
            if path.exists():
                rows.append(row(f"{run.name.removeprefix('px')} px", mark["mark_minutes"], mark["step"],
                                json.loads(path.read_text())))
    return rows


if __name__ == "__main__":
    print(HEAD)
    print("\n".join(reference_rows() + run_rows(Path(sys.argv[1]))))
