#!/usr/bin/env python
"""What PAD costs on a robot: plan latency at batch 1 for an SO-100-shaped observation (480x640 cameras,
6 joints), one and two cameras, per preset, against the robot's control period in the same run.

One plan is what `select_action` does with an empty action queue (what LeRobot's `predict_action` runs
every `n_action_steps` robot steps): both cameras resized and encoded, the text encoded, the solver's
denoising steps, the actions unqueued. Random weights: the cost does not depend on them. Printed per
preset and camera count:
    plan_ms       median wall time of one plan (2 cores unless --threads)
    per_step_ms   plan_ms / n_action_steps: the mean compute per robot step
    x_period      per_step_ms over the control period (1000 / --fps ms): below 1 keeps up on this CPU
    two/one       the two-camera plan over the one-camera plan of the same preset
    GFLOP/plan    the denoiser's forward FLOPs times the solver steps (what a GPU would have to do)

    HF_HUB_OFFLINE=1 .venv/bin/python benchmarks/bench_robot_latency.py
    ... --presets tiny compact small --image_size 32 --steps 10 --n_action_steps 4 --fps 30
    ... --config configs/pad_robot.json        (the robot config's preset, image size, steps and queue)
    ... --threads 1 --clock cpu                (CPU seconds of one thread: a busy machine does not bias it)
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")

import torch  # noqa: E402
from common import MODE, flop_counter, foreign_summary, measure  # noqa: E402
from lerobot.configs.types import FeatureType, PolicyFeature  # noqa: E402

from lerobot_pad.configuration_pad import PadConfig  # noqa: E402
from lerobot_pad.modeling_pad import PadPolicy  # noqa: E402

CAMERAS = ("observation.images.front", "observation.images.wrist")
JOINTS = 6


def robot_policy(preset: str, cameras: int, settings: dict) -> PadPolicy:
    inputs = {key: PolicyFeature(FeatureType.VISUAL, (3, 480, 640)) for key in CAMERAS[:cameras]}
    inputs["observation.state"] = PolicyFeature(FeatureType.STATE, (JOINTS,))
    outputs = {"action": PolicyFeature(FeatureType.ACTION, (JOINTS,))}
    config = PadConfig(model_size=preset, input_features=inputs, output_features=outputs, device="cpu", **settings)
    return PadPolicy(config).eval()


def robot_observation(cameras: int) -> dict:
    obs = {key: torch.rand(1, 3, 480, 640) for key in CAMERAS[:cameras]}
    return obs | {"observation.state": torch.rand(1, JOINTS) * 2 - 1, "task": ["pick up the red cube"]}


def plan_seconds(policy: PadPolicy, obs: dict, warmup: int, repeats: int) -> float:
    def plan():
        policy.reset()  # an empty queue: select_action plans
        policy.select_action(obs)

    with torch.inference_mode():
        return measure(plan, warmup, repeats)


def denoiser_gflops(policy: PadPolicy, obs: dict) -> float:
    """Forward FLOPs of one denoiser call at batch 1, in GFLOP."""
    s = policy.spec
    current, present, text = policy.inputs.observation(obs)
    from lerobot_pad.model.dit import IMAGE, POSE, Modality

    x = {IMAGE: Modality(torch.randn(1, s.n_future * s.latent_channels, s.latent_size, s.cameras * s.latent_size),
                         current[IMAGE], present[IMAGE]),
         POSE: Modality(torch.randn(1, s.pose_target_dim), current[POSE], present[POSE])}
    with torch.inference_mode(), flop_counter() as counter:
        policy.model(x, torch.zeros(1, dtype=torch.long), text)
    return counter.get_total_flops() / 1e9


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--presets", nargs="+", default=["tiny", "compact", "small"])
    parser.add_argument("--config", type=Path, default=None, help="take the settings of a train config file")
    parser.add_argument("--image_size", type=int, default=None, help="default: the preset's (32 for pixels)")
    parser.add_argument("--steps", type=int, default=None, help="solver steps (default: PadConfig's)")
    parser.add_argument("--n_action_steps", type=int, default=None, help="actions per plan (default: PadConfig's)")
    parser.add_argument("--fps", type=float, default=30.0, help="the robot's control rate (an SO-100: 30)")
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument("--clock", choices=("wall", "cpu"), default="wall",
                        help="cpu: this thread's CPU time (with --threads 1, not biased by other load)")
    parser.add_argument("--warmup", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=7)
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    MODE["clock"] = args.clock
    settings: dict = {}
    presets = args.presets
    if args.config is not None:
        policy_fields = json.loads(args.config.read_text())["policy"]
        keep = ("image_size", "num_inference_steps", "solver", "n_action_steps", "n_future_frames", "frame_interval",
                "frame_interval_s", "action_horizon_s", "action_horizon", "patch_size", "image_encoder")
        settings = {k: v for k, v in policy_fields.items() if k in keep}
        presets = [policy_fields.get("model_size", "compact")]
        if any(k.endswith("_s") for k in settings):
            settings["fps"] = args.fps  # horizons in seconds, counted at the robot's rate
    for name, value in (("image_size", args.image_size), ("num_inference_steps", args.steps),
                        ("n_action_steps", args.n_action_steps)):
        if value is not None:
            settings[name] = value
    period_ms = 1000.0 / args.fps
    print(f"threads {torch.get_num_threads()}, clock {args.clock}, control period {period_ms:.1f} ms ({args.fps:g} fps), settings {settings}")
    print(f"{'preset':<10}{'cameras':>8}{'tokens':>8}{'steps':>6}{'plan_ms':>10}{'per_step_ms':>13}{'x_period':>10}"
          f"{'two/one':>9}{'GFLOP/plan':>12}")
    for preset in presets:
        one = None
        for cameras in (1, 2):
            policy = robot_policy(preset, cameras, settings)
            obs = robot_observation(cameras)
            seconds = plan_seconds(policy, obs, args.warmup, args.repeats)
            c = policy.config
            per_step = 1000 * seconds / c.n_action_steps
            gflop = denoiser_gflops(policy, obs) * c.num_inference_steps
            ratio = "" if one is None else f"{seconds / one:.2f}"
            one = seconds if one is None else one
            print(f"{preset:<10}{cameras:>8}{policy.spec.num_tokens:>8}{c.num_inference_steps:>6}{1000 * seconds:>10.1f}"
                  f"{per_step:>13.1f}{per_step / period_ms:>10.2f}{ratio:>9}{gflop:>12.3f}")
    foreign, dropped = foreign_summary()
    print(f"other processes used {foreign:.2f} cores on average during the timed repeats ({dropped:.0%} redone)")


if __name__ == "__main__":
    main()
