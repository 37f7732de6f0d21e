#!/usr/bin/env python
"""CPU speed benchmark: PAD presets vs LeRobot's diffusion policy at a comparable parameter count.

Measures in one run, on this machine:
  1. training throughput (forward + backward + grad clip + AdamW step, fixed synthetic batch) and
     select_action latency at batch 1 (one full plan with each policy's default number of denoising
     steps, the same at an equal number of steps, and one bare denoiser call);
  2. the same for lerobot.policies.diffusion configured to a comparable trainable parameter count, on
     the same image resolution, state / action sizes and batch size;
  3. achieved GFLOP/s of each training step (torch.utils.flop_counter over one step / measured time)
     against a plain fp32 matmul measured in the same run.

Data loading and the pre/post-processors (normalisation) are not timed: both policies get ready
tensors. PAD's frozen text encoder caches one embedding per instruction, so after the warm-up it costs
a dict lookup; its weights are not trainable and not counted.

Usage (from the repo root):
    HF_HUB_OFFLINE=1 .venv/bin/python benchmarks/bench_speed.py
    HF_HUB_OFFLINE=1 .venv/bin/python benchmarks/bench_speed.py --quick --presets tiny
    HF_HUB_OFFLINE=1 .venv/bin/python benchmarks/bench_speed.py --presets tiny,small,small:64 --profile
A preset is `<model_size>[:<image_size>]` (image_size default: the config's, 32 for the CPU presets).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import platform
import statistics
import sys
import time
import warnings
from dataclasses import dataclass, field

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")

import torch  # noqa: E402
from lerobot.configs.types import FeatureType, PolicyFeature  # noqa: E402
from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig  # noqa: E402
from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy, SpatialSoftmax  # noqa: E402
from lerobot.policies.utils import get_output_shape  # noqa: E402
from torch import nn  # noqa: E402
from torch.utils.flop_counter import FlopCounterMode, sdpa_backward_flop_count, sdpa_flop_count  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
from lerobot_pad.configuration_pad import PadConfig  # noqa: E402
from lerobot_pad.diffusion import SOLVERS  # noqa: E402
from lerobot_pad.model.dit import IMAGE, POSE, Modality  # noqa: E402
from lerobot_pad.modeling_pad import PadPolicy  # noqa: E402

STATE_DIM = 4  # Meta-World: hand xyz + gripper
ACTION_DIM = 4
TASKS = ["reach the goal", "push the puck to the goal", "press the button from the top", "open the drawer"]

# Diffusion-policy configurations matched to the PAD presets' trainable parameter counts.
# backbone_layers: how many of resnet18's four stages are kept (4 = LeRobot's unmodified resnet18;
# fewer: the backbone is cut after that stage and the spatial-softmax pool rebuilt for its feature map,
# since resnet18 alone, 11.2M, is 8x PAD tiny). down_dims: the 1-D U-Net widths.
DP_MATCH = {
    "tiny": dict(backbone_layers=2, down_dims=(24, 48, 96)),
    "small": dict(backbone_layers=4, down_dims=(32, 64, 128)),
}
# Tried in this order for other presets: the first within --match_tolerance, else the closest.
DP_CANDIDATES = [
    dict(backbone_layers=b, down_dims=d)
    for b in (4, 3, 2)
    for d in ((32, 64, 128), (64, 128, 256), (128, 256, 512), (256, 512, 1024), (512, 1024, 2048))
]
RESNET_STAGE_END = {1: 5, 2: 6, 3: 7, 4: 8}  # children of resnet18 minus (avgpool, fc): conv1 bn1 relu maxpool l1..l4


# ------------------------------------------------------------------------------------------------------
# timing helpers
# ------------------------------------------------------------------------------------------------------
def _cpu_ticks() -> tuple[int, int]:
    """(busy ticks of the whole machine, ticks of this process) from /proc; (0, 0) elsewhere."""
    try:
        with open("/proc/stat") as f:
            values = [int(v) for v in f.readline().split()[1:]]
        with open("/proc/self/stat") as f:
            mine = f.read().rsplit(")", 1)[1].split()
        return sum(values) - values[3] - values[4], int(mine[11]) + int(mine[12])
    except (OSError, IndexError, ValueError):
        return 0, 0


TICK = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
MAX_FOREIGN = 0.3  # cores other processes may use during a repeat that is kept
# clock: "wall" (perf_counter, the default) or "cpu" (thread CPU time: with --threads 1 it does not
# count the time other processes hold the core). budget: seconds one measurement may spend redoing
# disturbed repeats / waiting for quiet.
MODE = {"clock": "wall", "budget": 15.0}
FOREIGN = []  # (seconds, cores used by other processes) of every timed repeat
DISTURBED = []  # one entry per measurement that could not get enough undisturbed repeats


def _foreign_cores(window: float) -> float:
    busy0, mine0 = _cpu_ticks()
    time.sleep(window)
    busy1, mine1 = _cpu_ticks()
    return max(0.0, ((busy1 - busy0) - (mine1 - mine0)) / TICK / window)


def measure(fn, warmup: int, repeats: int, inner: int = 1) -> float:
    """Median over `repeats` of the mean time of `inner` calls, in seconds.

    The machine may be shared: with 2 OpenMP threads on 2 cores, another process busy on one core
    slows small ops down 10-50x. A repeat during which other processes used more than MAX_FOREIGN
    cores is dropped and redone after waiting for quiet, within MODE["budget"] seconds; if too few
    clean repeats remain the measurement is marked disturbed and the fastest repeats are used.
    """
    clock = time.thread_time if MODE["clock"] == "cpu" else time.perf_counter
    for _ in range(warmup):
        fn()
    clean, dirty = [], []
    start = time.perf_counter()
    while len(clean) < repeats:
        busy0, mine0 = _cpu_ticks()
        w0, t0 = time.perf_counter(), clock()
        for _ in range(inner):
            fn()
        dt, wall = clock() - t0, time.perf_counter() - w0
        busy1, mine1 = _cpu_ticks()
        foreign = max(0.0, ((busy1 - busy0) - (mine1 - mine0)) / TICK / wall)
        FOREIGN.append((wall, foreign))
        ok = foreign <= MAX_FOREIGN or MODE["clock"] == "cpu"
        (clean if ok else dirty).append(dt / inner)
        if time.perf_counter() - start > MODE["budget"]:
            break
        if not ok:  # wait (briefly) for the other processes to go quiet
            while time.perf_counter() - start < MODE["budget"] and _foreign_cores(0.25) > MAX_FOREIGN:
                pass
    if len(clean) >= repeats:
        return statistics.median(clean)
    DISTURBED.append(1)
    return statistics.median(sorted(clean + dirty)[: max(1, repeats)])


def foreign_summary() -> tuple[float, float]:
    """(mean cores used by other processes over the timed repeats, share of repeats dropped)."""
    total = sum(dt for dt, _ in FOREIGN) or 1.0
    dropped = sum(f > MAX_FOREIGN for _, f in FOREIGN) if MODE["clock"] == "wall" else 0
    return sum(dt * f for dt, f in FOREIGN) / total, dropped / max(1, len(FOREIGN))


def n_trainable(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters() if p.requires_grad)


def flop_counter() -> FlopCounterMode:
    # On the CPU, SDPA dispatches to a flash kernel the counter does not know: count it as SDPA.
    def forward(query, key, value, *args, out_shape=None, **kwargs):
        return sdpa_flop_count(query, key, value)

    def backward(grad_out, query, key, value, *args, out_shape=None, **kwargs):
        return sdpa_backward_flop_count(grad_out, query, key, value)

    custom = {}
    for name, formula in (
        ("_scaled_dot_product_flash_attention_for_cpu", forward),
        ("_scaled_dot_product_flash_attention_for_cpu_backward", backward),
    ):
        op = getattr(torch.ops.aten, name, None)
        if op is not None:
            custom[op] = formula
    return FlopCounterMode(display=False, custom_mapping=custom)


def matmul_gflops(n: int, warmup: int, repeats: int) -> float:
    a, b = torch.randn(n, n), torch.randn(n, n)
    t = measure(lambda: torch.mm(a, b), warmup, repeats, inner=2)
    return 2 * n**3 / t / 1e9


# ------------------------------------------------------------------------------------------------------
# policies and batches
# ------------------------------------------------------------------------------------------------------
def features(image_size: int):
    inputs = {
        "observation.image": PolicyFeature(type=FeatureType.VISUAL, shape=(3, image_size, image_size)),
        "observation.state": PolicyFeature(type=FeatureType.STATE, shape=(STATE_DIM,)),
    }
    outputs = {"action": PolicyFeature(type=FeatureType.ACTION, shape=(ACTION_DIM,))}
    return inputs, outputs


def make_pad(model_size: str, image_size: int | None, **overrides) -> PadPolicy:
    probe = PadConfig(model_size=model_size, image_size=image_size, device="cpu")
    size = image_size or probe.image_size
    inputs, outputs = features(size)
    config = PadConfig(
        model_size=model_size, image_size=size, input_features=inputs, output_features=outputs, device="cpu",
        **overrides,
    )
    return PadPolicy(config)


def make_dp(image_size: int, backbone_layers: int, down_dims: tuple[int, ...], **overrides) -> DiffusionPolicy:
    inputs, outputs = features(image_size)
    config = DiffusionConfig(
        input_features=inputs, output_features=outputs, device="cpu", down_dims=tuple(down_dims),
        pretrained_backbone_weights=None, use_group_norm=True, **overrides
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        policy = DiffusionPolicy(config)
    if backbone_layers < 4:
        enc = policy.diffusion.rgb_encoder
        enc.backbone = enc.backbone[: RESNET_STAGE_END[backbone_layers]]
        feature_map = get_output_shape(enc.backbone, (1, 3, image_size, image_size))[1:]
        enc.pool = SpatialSoftmax(feature_map, num_kp=config.spatial_softmax_num_keypoints)
    return policy


def match_dp(model_size: str, image_size: int, target: int, tolerance: float, override: dict | None):
    """A diffusion policy whose trainable parameter count is close to `target`."""
    if override:
        spec = override
    elif model_size in DP_MATCH:
        spec = DP_MATCH[model_size]
    else:
        best, best_err = None, math.inf
        for cand in DP_CANDIDATES:
            err = abs(math.log(n_trainable(make_dp(image_size, **cand)) / target))
            if err <= math.log(tolerance):
                best = cand
                break
            if err < best_err:
                best, best_err = cand, err
        spec = best
    return make_dp(image_size, **spec), spec


def pad_train_batch(policy: PadPolicy, b: int) -> dict:
    c = policy.config
    s = c.image_size
    return {
        "observation.image": torch.rand(b, c.n_future_frames + 1, 3, s, s),
        "observation.state": torch.rand(b, c.n_future_frames + 1, STATE_DIM) * 2 - 1,
        "action": torch.rand(b, c.action_horizon, ACTION_DIM) * 2 - 1,
        "task": [TASKS[i % len(TASKS)] for i in range(b)],
    }


def pad_obs(policy: PadPolicy) -> dict:
    s = policy.config.image_size
    return {
        "observation.image": torch.rand(1, 3, s, s),
        "observation.state": torch.rand(1, STATE_DIM) * 2 - 1,
        "task": [TASKS[0]],
    }


def dp_train_batch(policy: DiffusionPolicy, b: int, image_size: int) -> dict:
    c = policy.config
    return {
        "observation.image": torch.rand(b, c.n_obs_steps, 3, image_size, image_size),
        "observation.state": torch.rand(b, c.n_obs_steps, STATE_DIM) * 2 - 1,
        "action": torch.rand(b, c.horizon, ACTION_DIM) * 2 - 1,
        "action_is_pad": torch.zeros(b, c.horizon, dtype=torch.bool),
    }


def dp_obs(image_size: int) -> dict:
    return {
        "observation.image": torch.rand(1, 3, image_size, image_size),
        "observation.state": torch.rand(1, STATE_DIM) * 2 - 1,
    }


# ------------------------------------------------------------------------------------------------------
# measurements
# ------------------------------------------------------------------------------------------------------
@dataclass
class Result:
    label: str
    params: int
    train_step_s: float = 0.0
    train_flops: float = 0.0
    default_steps: int = 0
    plan_default_s: float = 0.0
    plan_equal_s: float = 0.0
    call_s: float = 0.0
    n_action_steps: int = 1
    disturbed: bool = False
    notes: dict = field(default_factory=dict)

    @property
    def name(self) -> str:
        return self.label + (" *" if self.disturbed else "")

    def figures(self, batch_size: int, solver: str | None = None) -> dict:
        """What --json writes for this policy."""
        out = {
            "label": self.label, "trainable_params": self.params, "train_samples_per_s": batch_size / self.train_step_s,
            "train_gflop_per_step": self.train_flops / 1e9, "plan_steps": self.default_steps,
            "plan_latency_ms": self.plan_default_s * 1e3, "plan_latency_equal_steps_ms": self.plan_equal_s * 1e3,
            "denoiser_call_ms": self.call_s * 1e3, "actions_per_plan": self.n_action_steps,
            "env_step_ms_amortised": self.plan_default_s * 1e3 / self.n_action_steps, "disturbed": self.disturbed,
        }
        return out | ({"solver": solver} if solver else {})


def timed_into(spent: dict[str, float], key: str, fn):
    """`fn`, adding the seconds of each call to spent[key] (to split a measured run by part)."""

    def wrapper(*args, **kwargs):
        start = time.perf_counter()
        out = fn(*args, **kwargs)
        spent[key] += time.perf_counter() - start
        return out

    return wrapper


def autocast():
    """The --autocast context of every timed forward (training steps and plans of both policies)."""
    return torch.autocast("cpu", dtype=torch.bfloat16, enabled=MODE.get("autocast") == "bf16")


def train_step_fn(policy: nn.Module, batch: dict):
    optimizer = torch.optim.AdamW(policy.get_optim_params(), lr=1e-4, weight_decay=0.0)
    params = [p for g in optimizer.param_groups for p in g["params"]]

    def step():
        with autocast():
            loss, _ = policy.forward(batch)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, 1.0)
        optimizer.step()
        optimizer.zero_grad(set_to_none=True)

    return step


def count_train_flops(policy: nn.Module, batch: dict) -> float:
    counter = flop_counter()
    with counter:
        loss, _ = policy.forward(batch)
        loss.backward()
    policy.zero_grad(set_to_none=True)
    return float(counter.get_total_flops())


def bench_training(policy, batch, args) -> tuple[float, float]:
    policy.train()
    step = train_step_fn(policy, batch)
    t = measure(step, args.warmup, args.repeats, inner=args.train_inner)
    return t, count_train_flops(policy, batch)


def bench_pad(policy: PadPolicy, args, equal_steps: int) -> Result:
    r = Result(f"PAD {policy.config.model_size} @{policy.config.image_size}px", n_trainable(policy))
    n_disturbed = len(DISTURBED)
    r.notes["tokens"] = policy.spec.num_tokens
    r.train_step_s, r.train_flops = bench_training(policy, pad_train_batch(policy, args.batch_size), args)

    policy.eval()
    obs = pad_obs(policy)
    r.default_steps = policy.config.num_inference_steps
    r.n_action_steps = policy.config.n_action_steps

    def plan():  # as lerobot-eval's rollout calls it: under torch.inference_mode
        policy.reset()
        with torch.inference_mode(), autocast():
            policy.select_action(obs)

    r.plan_default_s = measure(plan, 1, args.plan_repeats)
    if equal_steps == r.default_steps:
        r.plan_equal_s = r.plan_default_s
    else:
        policy.config.num_inference_steps = equal_steps
        r.plan_equal_s = measure(plan, 1, args.plan_repeats)
        policy.config.num_inference_steps = r.default_steps

    with torch.no_grad():
        current, present, text = policy._conditioning(obs)
        s = policy.spec
        noisy = {
            IMAGE: torch.randn(1, s.n_future * s.latent_channels, s.latent_size, s.latent_size),
            POSE: torch.randn(1, s.pose_target_dim),
        }
        bundle = {n: Modality(v, current[n], present[n]) for n, v in noisy.items()}
        t = torch.tensor([500])

        def call():
            policy.model(bundle, t, text)

        r.call_s = measure(call, 3, args.repeats, inner=args.call_inner)
    r.disturbed = len(DISTURBED) > n_disturbed
    return r


def bench_dp(policy: DiffusionPolicy, spec: dict, image_size: int, args, equal_steps: int) -> Result:
    layers = spec["backbone_layers"]
    backbone = "resnet18" if layers == 4 else f"resnet18[:layer{layers}]"
    r = Result(f"DP {backbone} {tuple(spec['down_dims'])} @{image_size}px", n_trainable(policy))
    n_disturbed = len(DISTURBED)
    r.train_step_s, r.train_flops = bench_training(policy, dp_train_batch(policy, args.batch_size, image_size), args)

    policy.eval()
    obs = dp_obs(image_size)
    model = policy.diffusion
    r.default_steps = model.num_inference_steps
    r.n_action_steps = policy.config.n_action_steps

    def plan():  # as lerobot-eval's rollout calls it: under torch.inference_mode
        policy.reset()  # empty action queue: select_action runs one full denoising
        with torch.inference_mode(), autocast():
            policy.select_action(dict(obs))

    r.plan_default_s = measure(plan, 1, args.plan_repeats)
    if equal_steps == r.default_steps:
        r.plan_equal_s = r.plan_default_s
    else:
        model.num_inference_steps = equal_steps
        r.plan_equal_s = measure(plan, 1, args.plan_repeats)
        model.num_inference_steps = r.default_steps

    with torch.no_grad():
        c = policy.config
        batch = {
            "observation.state": obs["observation.state"][:, None].expand(1, c.n_obs_steps, STATE_DIM),
            "observation.images": obs["observation.image"][:, None, None].expand(1, c.n_obs_steps, 1, 3, image_size, image_size),
        }
        cond = model._prepare_global_conditioning(batch)
        sample = torch.randn(1, c.horizon, ACTION_DIM)
        t = torch.tensor([50])
        r.call_s = measure(lambda: model.unet(sample, t, global_cond=cond), 3, args.repeats, inner=args.call_inner)
    r.disturbed = len(DISTURBED) > n_disturbed
    return r


def profile_pad(policy: PadPolicy, args, rows: int = 20) -> None:
    """Where a PAD training step and a PAD plan spend their time (printed, not tabulated)."""
    from torch.profiler import ProfilerActivity, profile

    name = f"PAD {policy.config.model_size} @{policy.config.image_size}px"
    policy.train()
    batch = pad_train_batch(policy, args.batch_size)
    optimizer = torch.optim.AdamW(policy.get_optim_params(), lr=1e-4, weight_decay=0.0)
    params = [p for g in optimizer.param_groups for p in g["params"]]
    phases = {"forward": [], "backward": [], "clip_grad_norm": [], "AdamW step + zero_grad": []}
    for i in range(2 + args.repeats):
        t0 = time.perf_counter()
        loss, _ = policy.forward(batch)
        t1 = time.perf_counter()
        loss.backward()
        t2 = time.perf_counter()
        torch.nn.utils.clip_grad_norm_(params, 1.0)
        t3 = time.perf_counter()
        optimizer.step()
        optimizer.zero_grad(set_to_none=True)
        t4 = time.perf_counter()
        if i >= 2:
            for key, dt in zip(phases, (t1 - t0, t2 - t1, t3 - t2, t4 - t3), strict=True):
                phases[key].append(dt)
    print(f"\n### Profile: {name} training step, batch {args.batch_size} (medians, ms)\n")
    print(" | ".join(f"{k}: {statistics.median(v) * 1e3:.1f}" for k, v in phases.items()))
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(3):
            loss, _ = policy.forward(batch)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(params, 1.0)
            optimizer.step()
            optimizer.zero_grad(set_to_none=True)
    print("\ntorch.profiler, 3 training steps, top ops by self CPU time:\n")
    print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=rows))

    # A plan: time inside the denoiser, inside the DDIM scheduler steps, and the rest.
    policy.eval()
    obs = pad_obs(policy)
    spent = {"model": 0.0, "sampler.step": 0.0}
    model_forward = policy.model.forward
    policy.model.forward = timed_into(spent, "model", model_forward)
    for sampler in policy.diffusion.samplers.values():
        sampler.step = timed_into(spent, "sampler.step", sampler.step)
    try:
        policy.reset()
        policy.select_action(obs)  # warm-up
        totals = []
        for _ in range(args.plan_repeats):
            spent.update(model=0.0, **{"sampler.step": 0.0})
            policy.reset()
            t0 = time.perf_counter()
            policy.select_action(obs)
            totals.append((time.perf_counter() - t0, spent["model"], spent["sampler.step"]))
    finally:
        del policy.model.forward
        for sampler in policy.diffusion.samplers.values():
            del sampler.step
    total, in_model, in_sampler = sorted(totals)[len(totals) // 2]
    steps = policy.config.num_inference_steps
    print(
        f"\n### Profile: {name} plan at batch 1, {steps} steps: {total * 1e3:.0f} ms = denoiser "
        f"{in_model * 1e3:.0f} ms ({in_model / steps * 1e3:.2f} ms/call) + DDIM scheduler.step x{2 * steps} "
        f"{in_sampler * 1e3:.0f} ms + other {(total - in_model - in_sampler) * 1e3:.0f} ms\n"
    )


# ------------------------------------------------------------------------------------------------------
# report
# ------------------------------------------------------------------------------------------------------
def fmt_params(n: int) -> str:
    return f"{n / 1e6:.2f}M"


def print_tables(pairs, matmul: float, args, command: str) -> None:
    b = args.batch_size
    print("\n## Results\n")
    print(f"Command: `{command}`  ")
    print(
        f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"torch {torch.__version__}, {torch.get_num_threads()} threads; fp32 matmul "
        f"{args.matmul_size}x{args.matmul_size}: **{matmul:.0f} GFLOP/s**"
        + (" (disturbed)" if MODE.get("matmul_disturbed") else "") + ". "
        f"Medians of {args.repeats} repeats (plans: {args.plan_repeats}) after warm-up. "
        f"Other processes used {foreign_summary()[0]:.2f} cores on average during the timed repeats; "
        f"{100 * foreign_summary()[1]:.0f}% of the repeats were redone because of them; "
        f"{len(DISTURBED)} measurements stayed disturbed (rows marked *). Clock: "
        + ("thread CPU time (--cpu_time)" if MODE["clock"] == "cpu" else "wall") + ".\n"
    )
    print(f"### Training (forward + backward + grad clip + AdamW step, batch {b})\n")
    print("| policy | trainable params | samples/s | ms/step | GFLOP/step | GFLOP/s | % of matmul |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for pad, dp in pairs:
        for r in (pad, dp):
            gfs = r.train_flops / r.train_step_s / 1e9
            print(
                f"| {r.name} | {fmt_params(r.params)} | {b / r.train_step_s:.1f} | {r.train_step_s * 1e3:.0f} | "
                f"{r.train_flops / 1e9:.1f} | {gfs:.0f} | {100 * gfs / matmul:.0f}% |"
            )
    print("\n### Inference (batch 1; plan = one select_action with an empty queue)\n")
    eq = args.equal_steps
    print(
        f"| policy | default steps | plan ms (default) | plan ms ({eq} steps) | ms / denoiser call | "
        "actions / plan | ms / env step (default, amortised) |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|")
    for pad, dp in pairs:
        for r in (pad, dp):
            print(
                f"| {r.name} | {r.default_steps} | {r.plan_default_s * 1e3:.0f} | {r.plan_equal_s * 1e3:.0f} | "
                f"{r.call_s * 1e3:.2f} | {r.n_action_steps} | {r.plan_default_s * 1e3 / r.n_action_steps:.0f} |"
            )
    print("\n### Ratios PAD / diffusion policy (>1: PAD has more / is slower, except samples/s)\n")
    print(
        "| PAD preset | params | train samples/s | train GFLOP/sample | plan (defaults) | "
        f"plan ({eq} steps each) | denoiser call | env step (amortised) |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    for pad, dp in pairs:
        print(
            f"| {pad.name} | {pad.params / dp.params:.2f} | {dp.train_step_s / pad.train_step_s:.2f} | "
            f"{pad.train_flops / dp.train_flops:.1f} | {pad.plan_default_s / dp.plan_default_s:.2f} | "
            f"{pad.plan_equal_s / dp.plan_equal_s:.2f} | {pad.call_s / dp.call_s:.2f} | "
            f"{(pad.plan_default_s / pad.n_action_steps) / (dp.plan_default_s / dp.n_action_steps):.1f} |"
        )


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--presets", default="tiny,small", help="comma list of <model_size>[:<image_size>]")
    p.add_argument("--batch_size", type=int, default=32, help="training batch (both policies)")
    p.add_argument("--equal_steps", type=int, default=None, help="denoising steps of the equal-steps plan (default: PAD's)")
    p.add_argument("--quick", action="store_true", help="fewer repeats (about a third of the time)")
    p.add_argument("--repeats", type=int, default=None)
    p.add_argument("--warmup", type=int, default=None)
    p.add_argument("--matmul_size", type=int, default=2048)
    p.add_argument("--match_tolerance", type=float, default=1.5, help="max param ratio for the matched DP")
    p.add_argument("--dp_down_dims", default=None, help="override the matched DP U-Net, e.g. 64,128,256")
    p.add_argument("--dp_backbone_layers", type=int, default=None, help="resnet18 stages kept by the DP (1-4)")
    p.add_argument("--profile", action="store_true", help="where the first PAD preset's training step and plan spend time")
    p.add_argument("--threads", type=int, default=None, help="torch.set_num_threads (default: torch's)")
    p.add_argument("--budget", type=float, default=15.0, help="seconds one measurement may spend redoing repeats disturbed by other processes")
    p.add_argument("--cpu_time", action="store_true", help="time with thread CPU time and 1 thread: robust on a busy machine")
    p.add_argument("--solver", default=None, choices=sorted(SOLVERS), help="PAD's sampler (default: ddim)")
    p.add_argument("--pad_steps", type=int, default=None, help="PAD's default denoising steps (default: the config's, 75)")
    p.add_argument("--autocast", default="none", choices=["none", "bf16"],
                   help="run every timed forward under torch.autocast(cpu, bfloat16), as lerobot-train does with "
                   "ACCELERATE_MIXED_PRECISION=bf16")
    p.add_argument("--json", default=None, help="also write the figures per preset (PAD and DP) to this file")
    args = p.parse_args(argv)
    args.repeats = args.repeats or (3 if args.quick else 5)
    args.warmup = args.warmup or (1 if args.quick else 2)
    args.plan_repeats = 2 if args.quick else 3
    args.train_inner = 1 if args.quick else 2
    args.call_inner = 10 if args.quick else 20
    return args


def main(argv=None) -> None:
    args = parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    MODE["budget"] = args.budget
    MODE["autocast"] = args.autocast
    if args.cpu_time:
        MODE["clock"] = "cpu"
        torch.set_num_threads(1)
    torch.manual_seed(0)
    command = " ".join(
        ["HF_HUB_OFFLINE=1 .venv/bin/python benchmarks/bench_speed.py", *(sys.argv[1:] if argv is None else argv)]
    )
    start = time.perf_counter()
    matmul = matmul_gflops(args.matmul_size, warmup=2, repeats=args.repeats + 2)
    MODE["matmul_disturbed"] = bool(DISTURBED)
    print(f"fp32 matmul {args.matmul_size}x{args.matmul_size}: {matmul:.0f} GFLOP/s", flush=True)

    override = None
    if args.dp_down_dims or args.dp_backbone_layers:
        override = dict(
            backbone_layers=args.dp_backbone_layers or 4,
            down_dims=tuple(int(x) for x in (args.dp_down_dims or "32,64,128").split(",")),
        )
    pairs = []
    figures: dict[str, dict] = {}
    profiled = False
    for preset in args.presets.split(","):
        name, _, size = preset.strip().partition(":")
        overrides = {k: v for k, v in (("solver", args.solver), ("num_inference_steps", args.pad_steps)) if v}
        pad = make_pad(name, int(size) if size else None, **overrides)
        image_size = pad.config.image_size
        equal_steps = args.equal_steps or pad.config.num_inference_steps
        args.equal_steps = equal_steps
        dp, spec = match_dp(name, image_size, n_trainable(pad), args.match_tolerance, override)
        ratio = n_trainable(pad) / n_trainable(dp)
        flag = "" if 1 / args.match_tolerance <= ratio <= args.match_tolerance else "  (OUTSIDE tolerance)"
        print(
            f"[{preset}] PAD trainable params {n_trainable(pad):,} ({pad.spec.num_tokens} tokens) | "
            f"DP {spec} trainable params {n_trainable(dp):,} | ratio PAD/DP {ratio:.2f}{flag}",
            flush=True,
        )
        if args.profile and not profiled:
            profile_pad(pad, args)
            profiled = True
        t0 = time.perf_counter()
        rp = bench_pad(pad, args, equal_steps)
        print(f"  PAD: {args.batch_size / rp.train_step_s:.1f} samples/s, plan {rp.plan_default_s * 1e3:.0f} ms ({time.perf_counter() - t0:.0f} s)", flush=True)
        t0 = time.perf_counter()
        rd = bench_dp(dp, spec, image_size, args, equal_steps)
        print(f"  DP : {args.batch_size / rd.train_step_s:.1f} samples/s, plan {rd.plan_default_s * 1e3:.0f} ms ({time.perf_counter() - t0:.0f} s)", flush=True)
        pairs.append((rp, rd))
        figures[preset.strip()] = {"pad": rp.figures(args.batch_size, pad.config.solver), "dp": rd.figures(args.batch_size)}
        del pad, dp

    print_tables(pairs, matmul, args, command)
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"command": command, "matmul_gflops": matmul, "presets": figures}, f, indent=2)
        print(f"figures written to {args.json}")
    print(f"\nTotal benchmark time: {time.perf_counter() - start:.0f} s")


if __name__ == "__main__":
    with contextlib.suppress(KeyboardInterrupt):
        main()
