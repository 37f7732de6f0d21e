"""The difference in env success between two runs of the fair comparison, on the episodes both faced, with
two intervals: a bootstrap that resamples the episodes (the same initial states for both runs, so drawn
once for the pair, within each task) and each run's training seeds (drawn apart: the runs share no
weights), and Welch's interval on the training seeds' success rates alone; and two two-sided p-values: the
exact permutation test on the training seeds' success rates (every way of splitting the seeds of both runs
into two groups of their sizes), and the bootstrap's (twice the share of its draws on the far side of
zero)."""

from __future__ import annotations

import statistics
from collections import defaultdict
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

RESAMPLES = 20_000
INTERVAL = 0.95


@dataclass(frozen=True)
class Difference:
    """Run `a`'s success minus run `b`'s at one CPU mark, as fractions of the episodes.

    seeds_a, seeds_b: the training seeds of each run that were evaluated on every task.
    episodes: the (task, episode) pairs every one of those seeds was evaluated on, each with one initial state.
    difference: `a`'s success minus `b`'s, each the mean over its seeds of the mean over tasks of the task's
        success on those episodes (the held-out table's "all").
    low, high: the central `INTERVAL` of the bootstrap's differences. With one seed per run they hold the
        episodes' variation alone; with few seeds they understate the seeds' (three values resampled).
    seed_low, seed_high: Welch's `INTERVAL` interval on the seeds' success rates, the episodes held fixed;
        None with fewer than two seeds in a run.
    p_permutation: the exact seed-level permutation test's two-sided p-value (`permutation_p`); its
        smallest possible value is 2 / C(n_a + n_b, n_a): 0.1 with three seeds per run, 0.0079 with five.
    p_bootstrap: twice the share of the bootstrap's differences at or beyond zero on the side opposite to
        `difference` (at most 1).
    """

    a: str
    b: str
    mark_minutes: float
    seeds_a: int
    seeds_b: int
    episodes: int
    difference: float
    low: float
    high: float
    seed_low: float | None = None
    seed_high: float | None = None
    p_permutation: float = 1.0
    p_bootstrap: float = 1.0


def _successes(episodes: Iterable[dict], split: str, config: str, mark: float,
               tasks: Sequence[str]) -> dict[int, dict[tuple[str, int], int]]:
    """{training seed: {(task, episode): success}} of one run's checkpoint, for the seeds with every task."""
    found: dict[int, dict[tuple[str, int], int]] = defaultdict(dict)
    for row in episodes:
        if row["split"] == split and row["config"] == config and float(row["mark_minutes"]) == mark:
            found[int(row["seed"])][(row["task"], int(row["episode"]))] = int(row["success"])
    return {seed: hits for seed, hits in found.items() if {task for task, _ in hits} >= set(tasks)}


def welch_interval(a: Sequence[float], b: Sequence[float], level: float = INTERVAL) -> tuple[float, float] | None:
    """Welch's `level` interval on mean(a) - mean(b) for two independent samples; None with fewer than two
    values in either. Samples without spread give the difference itself at both ends; the ends are kept
    within [-1, 1], where a difference of success rates lies."""
    if len(a) < 2 or len(b) < 2:
        return None
    from scipy import stats

    difference = statistics.mean(a) - statistics.mean(b)
    va, vb = statistics.variance(a) / len(a), statistics.variance(b) / len(b)
    if va + vb == 0:
        return difference, difference
    dof = (va + vb) ** 2 / (va**2 / (len(a) - 1) + vb**2 / (len(b) - 1))
    half = float(stats.t.ppf(0.5 + level / 2, dof)) * (va + vb) ** 0.5
    return max(difference - half, -1.0), min(difference + half, 1.0)  # a difference of rates lies in [-1, 1]


def permutation_p(a: Sequence[float], b: Sequence[float]) -> float:
    """The exact two-sided permutation test of mean(a) - mean(b): the share of the C(len(a) + len(b),
    len(a)) ways of splitting the pooled values into groups of those sizes whose difference of means is at
    least as far from zero as the observed one (the observed split included, so never 0)."""
    from itertools import combinations

    pooled, n = [*a, *b], len(a)
    if not a or not b:
        raise ValueError(f"a permutation test needs values in both groups, got {len(a)} and {len(b)}")
    total = sum(pooled)
    observed = abs(statistics.mean(a) - statistics.mean(b))
    splits = extreme = 0
    for chosen in combinations(range(len(pooled)), n):
        in_a = sum(pooled[i] for i in chosen)
        splits += 1
        extreme += abs(in_a / n - (total - in_a) / len(b)) >= observed - 1e-12
    return extreme / splits


def paired_difference(episodes: Sequence[dict], split: str, a: str, b: str, mark: float, tasks: Sequence[str],
                      resamples: int = RESAMPLES, rng_seed: int = 0) -> Difference | None:
    """Run `a` (a configuration's name) against run `b` at CPU mark `mark` of `split`, on the episodes of
    `tasks` that all their complete seeds faced; None when either run has no seed evaluated on every task.

    Each bootstrap resample draws each task's episodes with replacement (once, for both runs: they faced
    the same initial states), and each run's training seeds with replacement (apart), and takes the
    difference of the two means; the interval is the central `INTERVAL` of those. Deterministic for one
    `rng_seed`."""
    runs = [_successes(episodes, split, config, mark, tasks) for config in (a, b)]
    if not all(runs):
        return None
    shared = set.intersection(*(set(hits) for run in runs for hits in run.values()))
    keys = sorted(key for key in shared if key[0] in tasks)
    by_task = defaultdict(list)
    for i, (task, _) in enumerate(keys):
        by_task[task].append(i)
    if set(by_task) != set(tasks):
        return None
    # [seeds, episodes] success matrices of the two runs over the shared episodes
    a_hits, b_hits = (np.array([[run[seed][key] for key in keys] for seed in sorted(run)], dtype=float) for run in runs)
    # each episode's weight in a mean over tasks of the task's mean: 1 / (its task's episodes * tasks)
    weight = np.array([1.0 / (len(by_task[task]) * len(by_task)) for task, _ in keys])
    per_seed_a, per_seed_b = (np.mean([hits[:, i].mean(axis=1) for i in by_task.values()], axis=0)
                              for hits in (a_hits, b_hits))  # [seeds]: the mean over tasks of each task's success
    difference = float(per_seed_a.mean() - per_seed_b.mean())

    rng = np.random.default_rng(rng_seed)
    episode_weight = np.zeros((resamples, len(keys)))  # how often each episode is drawn, per resample
    offsets = np.arange(resamples)[:, None] * len(keys)
    for indices in by_task.values():
        drawn = rng.choice(indices, size=(resamples, len(indices))) + offsets
        episode_weight += np.bincount(drawn.ravel(), minlength=episode_weight.size).reshape(episode_weight.shape)
    episode_weight *= weight

    def means(hits: np.ndarray) -> np.ndarray:
        seeds = rng.integers(0, len(hits), size=(resamples, len(hits)))  # [resamples, seeds drawn]
        per_seed = episode_weight @ hits.T  # [resamples, seeds]: each seed's success on the drawn episodes
        return np.take_along_axis(per_seed, seeds, axis=1).mean(axis=1)

    draws = means(a_hits) - means(b_hits)
    tail = (1 - INTERVAL) / 2
    low, high = np.quantile(draws, [tail, 1 - tail], method="inverted_cdf")  # values the draws can take
    seeds_only = welch_interval(per_seed_a.tolist(), per_seed_b.tolist())
    opposite = np.mean(draws <= 0) if difference > 0 else np.mean(draws >= 0) if difference < 0 else 0.5
    return Difference(a, b, mark, len(a_hits), len(b_hits), len(keys), difference, float(low), float(high),
                      *(seeds_only or (None, None)), p_permutation=permutation_p(per_seed_a.tolist(), per_seed_b.tolist()),
                      p_bootstrap=float(min(1.0, 2 * opposite)))


def _points(fraction: float) -> str:
    """A fraction in signed percentage points, one decimal, with no negative zero."""
    return f"{round(100 * fraction, 1) + 0.0:+.1f}"


def differences_markdown(episodes: Sequence[dict], split: str, pairs: Sequence[tuple[str, str]],
                         marks: Sequence[float], tasks: Sequence[str]) -> str:
    """A table of `paired_difference` for each (a, b) of `pairs` at each mark where both have a complete
    seed, in percentage points; "" when there is none."""
    lines = []
    for a, b in pairs:
        for mark in marks:
            found = paired_difference(episodes, split, a, b, mark, tasks)
            if found:
                welch = ("-" if found.seed_low is None
                         else f"{_points(found.seed_low)} to {_points(found.seed_high)}")
                lines.append(f"| {a} | {b} | {mark:g} | {found.seeds_a} / {found.seeds_b} | {found.episodes} | "
                             f"{_points(found.difference)} | {_points(found.low)} to {_points(found.high)} | {welch} | "
                             f"{found.p_permutation:.3f} | {found.p_bootstrap:.3f} |")
    if not lines:
        return ""
    level = f"{100 * INTERVAL:.0f}%"
    head = [f"| run | against | CPU-min | seeds | paired episodes | difference (points) | {level} bootstrap, episodes "
            f"and seeds | {level} Welch, seeds alone | p, seed permutation | p, bootstrap |",
            "|---|---|---:|---:|---:|---:|---|---|---:|---:|"]
    return "\n".join(head + lines) + "\n"
