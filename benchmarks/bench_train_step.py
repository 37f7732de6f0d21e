#!/usr/bin/env python
"""What a PAD training step spends, by shape, next to LeRobot's diffusion policy, in one run.

For each PAD shape (a CPU preset, or a preset with fields overridden) and for the diffusion-policy anchor
of bench_speed.py: trainable parameters, tokens, and the thread CPU time of one training step (forward,
backward, grad clip, AdamW; synthetic Meta-World-shaped batch) in float32 and under CPU bfloat16
autocast. Thread CPU time on one thread counts only what this process ran, so the figures hold on a
machine that other jobs share (less well than a quiet machine: caches and memory bandwidth are shared).

Usage (from the repo root):
    HF_HUB_OFFLINE=1 .venv/bin/python benchmarks/bench_train_step.py
    HF_HUB_OFFLINE=1 .venv/bin/python benchmarks/bench_train_step.py --shapes "tiny;compact" --repeats 3
A shape is `<model_size>[@<image_size>][,field=value...]`, e.g. `tiny@16` or `tiny,hidden_size=256,patch_size=4`.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

os.environ.setdefault("HF_HUB_OFFLINE", "1")

import torch  # noqa: E402
from common import dp_train_batch, make_dp, make_pad, n_trainable, pad_train_batch  # noqa: E402

DEFAULT_SHAPES = "tiny;tiny@16;compact;compact,hidden_size=256;small"
DP_ANCHOR = dict(backbone_layers=2, down_dims=(24, 48, 96))  # bench_speed's match for tiny


def parse_shape(text: str) -> tuple[str, int | None, dict]:
    head, *fields = text.split(",")
    name, _, size = head.partition("@")
    overrides = {}
    for item in fields:
        key, _, value = item.partition("=")
        overrides[key.strip()] = int(value)
    return name.strip(), int(size) if size else None, overrides


def step_seconds(policy: torch.nn.Module, batch: dict, bf16: bool, repeats: int) -> float:
    """Smallest thread CPU time of one training step over `repeats`, after two warm-up steps."""
    policy.train()
    optimizer = torch.optim.AdamW(policy.parameters(), lr=1e-4)

    def step() -> None:
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            loss, _ = policy.forward(batch)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(policy.parameters(), 1.0)
        optimizer.step()
        optimizer.zero_grad(set_to_none=True)

    step()
    step()
    times = []
    for _ in range(repeats):
        start = time.thread_time()
        step()
        times.append(time.thread_time() - start)
    return min(times)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--shapes", default=DEFAULT_SHAPES, help="';'-separated PAD shapes (see above)")
    p.add_argument("--batch_size", type=int, default=32)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--no_bf16", action="store_true", help="float32 only")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    torch.manual_seed(0)

    rows = []
    dp = make_dp(32, **DP_ANCHOR)
    dp_batch = dp_train_batch(dp, args.batch_size, 32)
    dp_fp32 = step_seconds(dp, dp_batch, False, args.repeats)
    dp_bf16 = None if args.no_bf16 else step_seconds(dp, dp_batch, True, args.repeats)
    label = f"DP resnet18[:layer2] {DP_ANCHOR['down_dims']} @32px"
    rows.append((label, "-", n_trainable(dp), dp_fp32, dp_bf16))
    print(f"{label}: {dp_fp32 * 1e3:.0f} ms", flush=True)
    for shape in args.shapes.split(";"):
        name, size, overrides = parse_shape(shape)
        policy = make_pad(name, size, **overrides)
        batch = pad_train_batch(policy, args.batch_size)
        c = policy.config
        label = f"PAD {shape}: depth {c.depth}, width {c.hidden_size}, patch {c.patch_size} @{c.image_size}px"
        fp32 = step_seconds(policy, batch, False, args.repeats)
        bf16 = None if args.no_bf16 else step_seconds(policy, batch, True, args.repeats)
        rows.append((label, str(policy.spec.num_tokens), n_trainable(policy), fp32, bf16))
        print(f"{label}: {fp32 * 1e3:.0f} ms", flush=True)
        del policy

    command = " ".join(["HF_HUB_OFFLINE=1 .venv/bin/python benchmarks/bench_train_step.py", *(argv or sys.argv[1:])])
    print(f"\nCommand: `{command}`  \nThread CPU time of one training step, batch {args.batch_size}, 1 thread, "
          f"best of {args.repeats}.\n")
    first_pad = rows[1][3] if len(rows) > 1 else None
    print("| policy | tokens | trainable params | ms / step fp32 | vs first PAD | vs DP | ms / step bf16 autocast | bf16 speed-up |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    for label, tokens, params, fp32, bf16 in rows:
        vs_pad = f"{fp32 / first_pad:.2f}" if first_pad else "-"
        b = "-" if bf16 is None else f"{bf16 * 1e3:.0f}"
        gain = "-" if bf16 is None else f"{fp32 / bf16:.2f}x"
        print(f"| {label} | {tokens} | {params / 1e6:.2f}M | {fp32 * 1e3:.0f} | {vs_pad} | {fp32 / dp_fp32:.2f} | {b} | {gain} |")


if __name__ == "__main__":
    main()
