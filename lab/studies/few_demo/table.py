"""Prints the pilot's table from its figures (figures/<run>_<mark>[tag].json, written by eval.sh) and the
runs' CPU ledgers (train/<run>/cpu_time.json): python table.py <pilot folder>."""

import json
import sys
from pathlib import Path


def ratios(values, baseline):
    return " / ".join(f"{v / b:.2f}" for v, b in zip(values, baseline, strict=True))


def main(folder: Path) -> None:
    print("| run | CPU-min | steps | first action / mean | chunk / mean | frames k=1/2/3 / copy "
          "| forward dynamics / copy | inverse dynamics first / mean |")
    print("|---|---:|---:|---:|---:|---|---|---:|")
    for path in sorted((folder / "figures").glob("*.json")):
        base, _, tag = path.stem.partition("+")  # <run>_<mark>[+<tag>]
        run, _, mark = base.rpartition("_")
        f = json.loads(path.read_text())
        ledger = json.loads((folder / "train" / run / "cpu_time.json").read_text())["checkpoints"]
        step = next(r["step"] for r in ledger if r["mark_minutes"] == float(mark))
        name = f"{run}{' (' + tag + ')' if tag else ''}"
        print(f"| {name} | {float(mark):g} | {step} | {f['action_first_mae'] / f['mean_action_first_mae']:.2f} "
              f"| {f['action_chunk_mae'] / f['mean_action_chunk_mae']:.2f} | {ratios(f['image_mse'], f['copy_current_mse'])} "
              f"| {ratios(f['forward_dynamics_image_mse'], f['copy_current_mse'])} "
              f"| {f['inverse_dynamics_action_first_mae'] / f['mean_action_first_mae']:.2f} |")


if __name__ == "__main__":
    main(Path(sys.argv[1] if len(sys.argv) > 1 else "."))
