#!/usr/bin/env python
"""PAD at the robot's rate: LeRobot 0.7's own `lerobot-rollout` on its Meta-World sim robot (80 Hz), with
`--inference.type=sync` and `rtc`, for the `compact` defaults and `configs/pad_robot.json`.

Each run builds an untrained checkpoint with the sim robot's features (one 480x480 camera, 4-d state and
action; the cost does not depend on the weights; horizons in seconds counted at 80 fps) and runs
lerobot-rollout unchanged for `--duration` seconds in a child process, in which every PAD plan
(`PadPolicy.predict`, what select_action and predict_action_chunk run) is timed. Printed per run:
    cadence_hz      lerobot-rollout's effective cadence (its cadence summary) against --fps
    plan_p50/p99    wall ms of one PAD plan (no frame is decoded: a plan denoises, nothing is drawn)
    plans           plans made during the run
    late            ticks over the loop's budget (1000 / fps ms), of the ticks judged
    starved         ticks without an action to send (lerobot-rollout's status line)
    sim_step_ms     mean ms of the sim's own step (the summary's `send`: env step + 480x480 render): the
                    anchor, the loop cannot beat it
    plan/sim        plan_p50 over sim_step_ms

    LEROBOT_PAD_VENV=.venv-lerobot-0.7 OMP_NUM_THREADS=1 MUJOCO_GL=egl \
        .venv-lerobot-0.7/bin/python benchmarks/bench_rollout.py --threads 1 --duration 20
    ... --configs compact configs/pad_robot.json --inference sync rtc --threads 2
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("MUJOCO_GL", "egl")

ROOT = Path(__file__).resolve().parents[1]
TASK, INSTRUCTION, FPS = "button-press-topdown-v3", "Press the button from the top", 80
RENAME = {"observation.images.image": "observation.image"}
TIMINGS_ENV = "LEROBOT_PAD_BENCH_TIMINGS"


def checkpoint(config_name: str, folder: Path) -> Path:
    """An untrained PAD checkpoint (config.json, weights, processors) shaped for the Meta-World sim robot."""
    import torch
    from lerobot.configs.types import FeatureType, PolicyFeature

    from lerobot_pad import PadConfig, PadPolicy
    from lerobot_pad.processor_pad import make_pad_pre_post_processors

    settings: dict = {}
    if config_name != "compact":
        settings = json.loads((ROOT / config_name).read_text())["policy"]
        settings = {k: v for k, v in settings.items() if k not in ("type", "push_to_hub", "device")}
    inputs = {"observation.image": PolicyFeature(FeatureType.VISUAL, (3, 480, 480)),
              "observation.state": PolicyFeature(FeatureType.STATE, (4,))}
    outputs = {"action": PolicyFeature(FeatureType.ACTION, (4,))}
    config = PadConfig(input_features=inputs, output_features=outputs, device="cpu", push_to_hub=False,
                       latent_cache="off", **settings)
    config.use_fps(FPS)
    stats = {key: {"min": -torch.ones(4), "max": torch.ones(4), "mean": torch.zeros(4), "std": torch.ones(4)}
             for key in ("observation.state", "action")}
    policy = PadPolicy(config, dataset_stats=stats)
    policy.save_pretrained(folder)
    for processor in make_pad_pre_post_processors(config, dataset_stats=stats):
        processor.save_pretrained(folder)
    return folder


def child(argv: list[str]) -> None:
    """lerobot-rollout's main() with every PAD plan timed; the timings go to $LEROBOT_PAD_BENCH_TIMINGS."""
    import atexit
    import time

    from lerobot.scripts import lerobot_rollout

    from lerobot_pad.modeling_pad import PadPolicy

    timings: list[float] = []
    predict = PadPolicy.predict

    def timed(self, *args, **kwargs):
        start = time.perf_counter()
        try:
            return predict(self, *args, **kwargs)
        finally:
            timings.append(time.perf_counter() - start)

    PadPolicy.predict = timed
    atexit.register(lambda: Path(os.environ[TIMINGS_ENV]).write_text(json.dumps(timings)))
    sys.argv = ["lerobot-rollout", *argv]
    lerobot_rollout.main()


def summary(log: str) -> dict[str, float]:
    """lerobot-rollout's cadence summary and last status line, as numbers."""
    block = log[log.rindex("Cadence summary"):]
    judged = re.search(r"(\d+) ticks, (\d+) judged", block)
    late = re.search(r"ticks over the [\d.]+ ms work budget: (\d+)/(\d+)", block)
    send = re.search(r"send +mean +([\d.]+) ms", block)
    starved = re.findall(r"starved (\d+)", log)
    return {
        "cadence_hz": float(re.search(r"effective cadence: ([\d.]+) Hz", block).group(1)),
        "ticks": int(judged.group(2)),
        "late": int(late.group(1)) if late else 0,
        "starved": int(starved[-1]) if starved else 0,
        "sim_step_ms": float(send.group(1)) if send else float("nan"),
    }


def percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, round(q * (len(ordered) - 1)))] if ordered else float("nan")


def run(config_name: str, inference: str, threads: int, duration: float, work: Path) -> dict:
    folder = checkpoint(config_name, work / re.sub(r"\W", "_", config_name))
    flags = [f"--inference.type={inference}"]
    if inference == "rtc":  # ask for the next plan as soon as one arrives (the sim slows the loop far below 80 Hz)
        flags += ["--inference.queue_threshold=1000"]
    argv = ["--robot.type=sim", "--robot.env.type=metaworld", f"--robot.env.task={TASK}", f"--policy.path={folder}",
            "--policy.device=cpu", "--strategy.type=base", f"--duration={duration}", f"--fps={FPS}",
            f"--task={INSTRUCTION}", f"--rename_map={json.dumps(RENAME)}", *flags]
    timings = work / "timings.json"
    env = dict(os.environ, OMP_NUM_THREADS=str(threads), **{TIMINGS_ENV: str(timings)})
    result = subprocess.run([sys.executable, __file__, "--child", *argv], env=env, capture_output=True, text=True,
                            timeout=duration + 900, check=False)
    log = result.stdout + result.stderr
    if result.returncode != 0 or "Cadence summary" not in log:
        raise SystemExit(f"lerobot-rollout failed ({config_name}, {inference}):\n{log[-4000:]}")
    plans = json.loads(timings.read_text())
    out = summary(log) | {"plan_p50_ms": 1000 * percentile(plans, 0.5), "plan_p99_ms": 1000 * percentile(plans, 0.99),
                          "plans": len(plans)}
    out["plan/sim"] = out["plan_p50_ms"] / out["sim_step_ms"]
    return out


def main() -> None:
    if sys.argv[1:2] == ["--child"]:
        child(sys.argv[2:])
        return
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--configs", nargs="+", default=["compact", "configs/pad_robot.json"])
    parser.add_argument("--inference", nargs="+", default=["sync", "rtc"], choices=["sync", "rtc"])
    parser.add_argument("--threads", type=int, default=1, help="OMP_NUM_THREADS of the rollout")
    parser.add_argument("--duration", type=float, default=20.0, help="seconds of each rollout")
    args = parser.parse_args()
    header = ("config", "inference", "cadence_hz", "plan_p50_ms", "plan_p99_ms", "plans", "late", "starved",
              "sim_step_ms", "plan/sim")
    print(f"lerobot-rollout on the Meta-World sim robot at {FPS} Hz, {args.threads} thread(s), {args.duration:g} s each")
    print(" | ".join(header))
    with tempfile.TemporaryDirectory() as tmp:
        for config_name in args.configs:
            for inference in args.inference:
                r = run(config_name, inference, args.threads, args.duration, Path(tmp))
                print(f"{config_name} | {inference} | {r['cadence_hz']:.2f} | {r['plan_p50_ms']:.0f} | {r['plan_p99_ms']:.0f} | "
                      f"{r['plans']} | {r['late']}/{r['ticks']} | {r['starved']} | {r['sim_step_ms']:.0f} | "
                      f"{r['plan/sim']:.2f}", flush=True)


if __name__ == "__main__":
    main()
