"""How fast this machine's CPU trains, against the reference machine: the unit that makes CPU budgets
comparable across machines.

A CPU-second of one machine is not a CPU-second of another (the fair comparison's runs span several
machines, one per session). `measure_speed()` times a fixed single-thread training workload, a small
convolutional net and a transformer block, forward, backward and AdamW (what the compared policies
spend their steps on), and returns this machine's CPU seconds per reference CPU second: 2.0 on a
machine that takes twice the reference's time. `lerobot-pad-train --cpu_speed` then counts CPU time in
reference seconds, so a 20-minute mark buys the same compute on every machine (to the extent that the
policies' steps slow down alike, which `docs/results.md` measures).
"""

from __future__ import annotations

import platform
import statistics
import sys
import time
from pathlib import Path

# Best thread CPU seconds of `_workload` on the reference machine (the one the fair sweep restarted on,
# 2026-12-18, an AMD EPYC, while its two cores trained); `WORKLOAD_VERSION` changes with the workload.
REFERENCE_SECONDS = 1.31
WORKLOAD_VERSION = 1


def _workload(steps: int = 6) -> None:
    import torch
    from torch import nn

    torch.manual_seed(0)
    conv = nn.Sequential(nn.Conv2d(3, 32, 3, padding=1), nn.GroupNorm(8, 32), nn.ReLU(),
                         nn.Conv2d(32, 64, 3, stride=2, padding=1), nn.ReLU(), nn.Conv2d(64, 64, 3, padding=1))
    block = nn.TransformerEncoderLayer(192, 6, 768, batch_first=True, dropout=0.0)
    optimizer = torch.optim.AdamW([*conv.parameters(), *block.parameters()], lr=1e-4)
    images, tokens = torch.randn(16, 3, 64, 64), torch.randn(32, 65, 192)
    for _ in range(steps):
        loss = conv(images).square().mean() + block(tokens).square().mean()
        loss.backward()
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
