"""How fast this machine's CPU trains, against the reference machine: the unit that makes CPU budgets
comparable across machines.

A CPU-second of one machine is not a CPU-second of another (the fair comparison's runs span several
machines, one per session). `measure_speed()` times a fixed single-thread training workload (`_workload`)
and returns this machine's CPU seconds per reference CPU second: 2.0 on a
machine that takes twice the reference's time. No method owns the unit: the workload is built from all
three compared methods' training steps. `lerobot-pad-train --cpu_speed` then counts CPU time in
reference seconds, so a 20-minute mark buys the same compute on every machine (to the extent that the
policies' steps slow down alike, which `docs/results.md` measures).
"""

from __future__ import annotations

import platform
import statistics
import sys
import time
from pathlib import Path

# Best thread CPU seconds of `_workload` on the reference machine; `WORKLOAD_VERSION` changes with the
# workload. Version 2 (2026-12-25): the reference is the machine that started the sweep under review
# (docs/results.md, "The comparison under review"), its best of 3 beside a pip install on the other core.
REFERENCE_SECONDS = 1.96
WORKLOAD_VERSION = 2


def _workload(steps: int = 2) -> None:
    """Training steps shaped like each compared method's, one third of the work each: ResNet18 on 48 px
    crops with a 1-D convolutional U-Net stage (LeRobot's diffusion policy), ResNet18 on 32 px frames with
    an encoder-decoder transformer of width 256 (ACT), and DiT blocks of width 192 on 65 tokens (PAD's
    compact preset); forward, backward and AdamW, batch 32."""
    import torch
    from torch import nn
    from torchvision.models import resnet18

    torch.manual_seed(0)
    dp_backbone, act_backbone = resnet18(num_classes=64), resnet18(num_classes=256)
    unet = nn.Sequential(nn.Conv1d(4 + 64, 128, 5, padding=2), nn.GroupNorm(8, 128), nn.Mish(),
                         nn.Conv1d(128, 256, 5, padding=2), nn.GroupNorm(8, 256), nn.Mish(), nn.Conv1d(256, 4, 1))
    act = nn.Transformer(256, 8, num_encoder_layers=4, num_decoder_layers=1, dim_feedforward=1024, dropout=0.0,
                         batch_first=True)
    dit = nn.Sequential(*(nn.TransformerEncoderLayer(192, 6, 768, batch_first=True, dropout=0.0) for _ in range(4)))
    modules = (dp_backbone, act_backbone, unet, act, dit)
    optimizer = torch.optim.AdamW([p for m in modules for p in m.parameters()], lr=1e-4)
    dp_images, act_images = torch.randn(32, 3, 42, 42), torch.randn(32, 3, 32, 32)
    actions, queries, tokens = torch.randn(32, 4, 16), torch.randn(32, 20, 256), torch.randn(32, 65, 192)
    for _ in range(steps):
        features = dp_backbone(dp_images)[:, :, None].expand(-1, -1, 16)
        dp_loss = unet(torch.cat([actions, features], dim=1)).square().mean()
        memory = act_backbone(act_images)[:, None]
        act_loss = act(torch.cat([memory, tokens[:, :1, :1].expand(-1, 1, 256)], dim=1), queries).square().mean()
        (dp_loss + act_loss + dit(tokens).square().mean()).backward()
        optimizer.step()
        optimizer.zero_grad(set_to_none=True)


def workload_seconds(repeats: int = 5) -> float:
    """The best thread CPU seconds of the workload over `repeats` runs, on one thread."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        _workload(1)  # warm-up: allocations, kernels chosen
        times = []
        for _ in range(repeats):
            start = time.thread_time()
            _workload()
            times.append(time.thread_time() - start)
    finally:
        torch.set_num_threads(threads)
    return min(times)


def measure_speed(repeats: int = 5, agree: float = 0.1, max_rounds: int = 5) -> dict:
    """{"cpu_speed": this machine's CPU seconds per reference second, "seconds": the workload's, "cpu":
    the processor's name, "workload_version", "rounds": each round's best seconds}.

    The workload runs in rounds of `repeats` until two rounds' bests agree within `agree` (a fraction), at
    most `max_rounds`, and the best of all rounds counts. A virtual machine's thread time also runs while
    its host makes it wait, so a burst of load on the host can make a whole round slow (docs/results.md), and
    the speed it would give makes every training of the benchmark that much longer. Load that lasts through
    two rounds (about 7 s each) still passes. Rounds that never agree are reported (stderr) and their best
    counts."""
    if max_rounds < 2:
        raise ValueError(f"max_rounds must be at least 2 (two rounds to agree), got {max_rounds}")
    rounds = [workload_seconds(repeats)]
    while len(rounds) < max_rounds and not _agreeing(rounds, agree):
        rounds.append(workload_seconds(repeats))
    if not _agreeing(rounds, agree):
        print(f"cpu_speed: no two rounds of the workload agreed within {agree:.0%} "
              f"({', '.join(f'{r:.3f} s' for r in rounds)}); the machine may be loaded: the best counts", file=sys.stderr)
    seconds = min(rounds)
    return {"cpu_speed": round(seconds / REFERENCE_SECONDS, 3), "seconds": round(seconds, 4), "cpu": cpu_name(),
            "workload_version": WORKLOAD_VERSION, "rounds": [round(r, 4) for r in rounds]}


def _agreeing(rounds: list[float], agree: float) -> bool:
    """Whether the last round's best and an earlier one's differ by at most `agree` of the smaller."""
    return any(abs(rounds[-1] - r) <= agree * min(rounds[-1], r) for r in rounds[:-1])


def cpu_name() -> str:
    info = Path("/proc/cpuinfo")
    if info.exists():
        for line in info.read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    return platform.processor() or platform.machine()


if __name__ == "__main__":  # prints the workload's seconds, e.g. to set REFERENCE_SECONDS
    runs = [workload_seconds() for _ in range(3)]
    print(f"{cpu_name()}: best {min(runs):.4f} s, median {statistics.median(runs):.4f} s of {runs}")
