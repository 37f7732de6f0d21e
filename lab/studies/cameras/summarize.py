"""Rows per run and the mean (range) per configuration of the camera experiment; copies the raw figures
into docs/results/cameras/."""
import json
import shutil
import sys
from pathlib import Path

FRONT, WRIST = "observation.images.front", "observation.images.wrist"
out_dir = Path(sys.argv[1])
out_dir.mkdir(parents=True, exist_ok=True)
rows = {}
for run in sorted(Path("runs").glob("*/seed*")):
    name, seed = run.parent.name, run.name
    figures = json.loads((run / "heldout_cameras.json").read_text())
    ledger = json.loads((run / "cpu_time.json").read_text())
    last = ledger[-1] if isinstance(ledger, list) else ledger["checkpoints"][-1]
    front = figures.get(f"image_ratio/{FRONT}", figures["image_ratio"])
    wrist = figures.get(f"image_ratio/{WRIST}")
    rows.setdefault(name, []).append((seed, last["step"], figures["action_first_ratio"], figures["action_chunk_ratio"], front, wrist))
    shutil.copy(run / "heldout_cameras.json", out_dir / f"{name}_{seed}_figures.json")
    shutil.copy(run / "cpu_time.json", out_dir / f"{name}_{seed}_cpu_time.json")

def fmt(values):
    m = sum(values) / len(values)
    return f"{m:.2f} ({min(values):.2f}-{max(values):.2f})"

print("| configuration | seeds | steps at 6 CPU-min | first action / mean action | chunk / mean action | front k=1,2,3 / copy | wrist k=1,2,3 / copy |")
print("|---|---:|---:|---:|---:|---|---|")
for name, runs in rows.items():
    steps = [r[1] for r in runs]
    front = " · ".join(fmt([r[4][k] for r in runs]) for k in range(3))
    wrist = " · ".join(fmt([r[5][k] for r in runs]) for k in range(3)) if runs[0][5] else "not predicted"
    print(f"| {name} | {len(runs)} | {min(steps)}-{max(steps)} | {fmt([r[2] for r in runs])} | {fmt([r[3] for r in runs])} | {front} | {wrist} |")
print()
for name, runs in rows.items():
    for r in runs:
        print(name, r[0], r[1], round(r[2], 3), round(r[3], 3), [round(x, 3) for x in r[4]], r[5] and [round(x, 3) for x in r[5]])
