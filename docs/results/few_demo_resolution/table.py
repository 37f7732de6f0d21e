"""The resolution pilot's table: each run's offline figures per checkpoint, beside the experiment's 32 px run.

    python docs/results/few_demo_resolution/table.py docs/results/few_demo_resolution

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


def _floats(text: str) -> list[float]:
    return [float(v) for v in text.split("/")]


def reference_rows() -> list[str]:
    rows = []
    with FAIR_OFFLINE.open(newline="") as f:
        for r in csv.DictReader(f):
            if (r["split"], r["config"], r["seed"]) == ("few_demo", "pad_robot", "3"):
                first, inverse = float(r["action_first_ratio"]), float(r["inverse_dynamics_action_first_ratio"])
                rows.append(f"| 32 px (the experiment's) | {float(r['mark_minutes']):g} | {r['step']} | {first:.3f} "
                            f"| {inverse:.3f} | {first - inverse:+.3f} | {float(r['action_chunk_ratio']):.3f} "
                            f"| {ratios(_floats(r['image_ratio']))} | {ratios(_floats(r['forward_dynamics_image_ratio']))} |")
    return rows


def run_rows(folder: Path) -> list[str]:
    rows = []
    for run in sorted(p for p in folder.iterdir() if (p / "cpu_time.json").exists()):
        for mark in json.loads((run / "cpu_time.json").read_text())["checkpoints"]:
            path = run / f"offline_{mark['step']:09d}.json"
            if not path.exists():
                continue
            d = json.loads(path.read_text())
            first, inverse = d["action_first_ratio"], d["inverse_dynamics_action_first_ratio"]
            rows.append(f"| {run.name.removeprefix('px')} px | {mark['mark_minutes']:g} | {mark['step']} | {first:.3f} "
                        f"| {inverse:.3f} | {first - inverse:+.3f} | {d['action_chunk_ratio']:.3f} "
                        f"| {ratios(d['image_ratio'])} | {ratios(d['forward_dynamics_image_ratio'])} |")
    return rows


if __name__ == "__main__":
    print(HEAD)
    print("\n".join(reference_rows() + run_rows(Path(sys.argv[1]))))
