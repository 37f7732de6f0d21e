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
import os
import platform
import statistics
import sys
import time

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")

import torch  # noqa: E402
from common import (  # noqa: E402
    ACTION_DIM,
    DISTURBED,
    MODE,
    STATE_DIM,
    Result,
    autocast,
    bench_training,
    dp_obs,
    dp_train_batch,
    foreign_summary,
    make_pad,
    match_dp,
    matmul_gflops,
    measure,
    n_trainable,
    pad_obs,
    pad_train_batch,
    timed_into,
)
from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy  # noqa: E402

from lerobot_pad.diffusion import SOLVERS  # noqa: E402
from lerobot_pad.model.dit import IMAGE, POSE, Modality  # noqa: E402
from lerobot_pad.modeling_pad import PadPolicy  # noqa: E402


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
        current, present, text = policy.inputs.conditioning(obs)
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
