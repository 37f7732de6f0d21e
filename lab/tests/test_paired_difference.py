"""The paired difference in success between two runs (lerobot_pad_lab.paired_difference): the
episodes are drawn once for both runs, each run's training seeds apart, and a run lacking a task has none."""

from __future__ import annotations

import pytest

from lerobot_pad_lab.paired_difference import (
    differences_markdown,
    paired_difference,
    permutation_p,
    welch_interval,
)

TASKS = ("press", "slide")


def _rows(config: str, successes: dict[int, dict[str, list[int]]], mark: float = 40.0) -> list[dict]:
    """Episode rows of `config`: {training seed: {task: success of episodes 0, 1, ...}}."""
    return [{"split": "few_demo", "config": config, "seed": seed, "mark_minutes": mark, "task": task, "episode": e,
             "success": hit} for seed, tasks in successes.items() for task, hits in tasks.items()
            for e, hit in enumerate(hits)]


def test_a_run_that_solves_every_episode_leads_one_that_solves_none_by_the_whole_range():
    rows = _rows("a", {1: {t: [1] * 10 for t in TASKS}}) + _rows("b", {1: {t: [0] * 10 for t in TASKS}})
    found = paired_difference(rows, "few_demo", "a", "b", 40.0, TASKS)
    assert (found.difference, found.low, found.high) == (1.0, 1.0, 1.0)
    assert (found.seeds_a, found.seeds_b, found.episodes) == (1, 1, 20)


def test_the_episodes_are_drawn_once_for_both_runs():
    # the same episodes solved by both: paired, no resample can tell them apart; drawn apart, half of 20
    # episodes solved would give an interval some 60 points wide (+-30)
    same = {1: {t: [1, 0] * 5 for t in TASKS}}
    found = paired_difference(_rows("a", same) + _rows("b", same), "few_demo", "a", "b", 40.0, TASKS)
    assert (found.difference, found.low, found.high) == (0.0, 0.0, 0.0)
    # one episode of difference in twenty: the interval is of the one discordant episode's weight
    other = {1: {"press": [1, 0] * 5, "slide": [1, 1] + [1, 0] * 4}}
    found = paired_difference(_rows("a", other) + _rows("b", same), "few_demo", "a", "b", 40.0, TASKS)
    assert found.difference == pytest.approx(0.05) and found.low == 0.0 and 0.05 <= found.high <= 0.15 + 1e-9


def test_the_episodes_are_drawn_within_each_task():
    # a solves every press and no slide, b the reverse: each task keeps its share of every resample, so each
    # run's success is one half in all of them; drawn across tasks, the shares would move
    a = _rows("a", {1: {"press": [1] * 10, "slide": [0] * 10}})
    b = _rows("b", {1: {"press": [0] * 10, "slide": [1] * 10}})
    found = paired_difference(a + b, "few_demo", "a", "b", 40.0, TASKS)
    assert (found.difference, found.low, found.high) == (0.0, 0.0, 0.0)


def test_the_difference_weights_each_task_alike_as_the_success_table_does():
    # 10 press episodes all solved, 2 slide episodes none: the mean over tasks is one half, not 10/12
    a = _rows("a", {1: {"press": [1] * 10, "slide": [0] * 2}})
    b = _rows("b", {1: {"press": [0] * 10, "slide": [0] * 2}})
    found = paired_difference(a + b, "few_demo", "a", "b", 40.0, TASKS)
    assert found.difference == 0.5 and found.low == found.high == 0.5


def test_each_runs_training_seeds_are_drawn_apart():
    # two runs with the same three disagreeing seeds: drawn together no resample would tell them apart
    spread = {1: {t: [1] * 10 for t in TASKS}, 2: {t: [1, 0] * 5 for t in TASKS}, 3: {t: [0] * 10 for t in TASKS}}
    found = paired_difference(_rows("a", spread) + _rows("b", spread), "few_demo", "a", "b", 40.0, TASKS)
    assert found.difference == pytest.approx(0.0) and found.low <= -0.3 and found.high >= 0.3


def test_welchs_interval_on_the_seeds_matches_scipys():
    from scipy import stats

    a, b = [0.5, 0.7, 0.95], [0.1, 0.2, 0.3]
    expected = stats.ttest_ind(a, b, equal_var=False).confidence_interval(0.95)
    assert welch_interval(a, b) == pytest.approx((expected.low, expected.high))
    assert welch_interval([0.5], b) is None  # one seed: no spread to measure
    assert welch_interval([0.5, 0.5], [0.2, 0.2]) == pytest.approx((0.3, 0.3))
    assert welch_interval([1.0, 0.9, 1.0], [0.0, 0.1, 0.0])[1] == 1.0  # kept within the rates' range


def test_training_seeds_that_disagree_widen_the_interval():
    half = {t: [1, 0] * 5 for t in TASKS}
    steady = _rows("a", {1: half, 2: half, 3: half})
    spread = _rows("a", {1: {t: [1] * 10 for t in TASKS}, 2: half, 3: {t: [0] * 10 for t in TASKS}})
    b = _rows("b", {1: half, 2: half, 3: half})
    narrow = paired_difference(steady + b, "few_demo", "a", "b", 40.0, TASKS)
    wide = paired_difference(spread + b, "few_demo", "a", "b", 40.0, TASKS)
    assert narrow.difference == 0.0 and wide.difference == pytest.approx(0.0)
    assert (narrow.low, narrow.high) == (0.0, 0.0)
    assert wide.low <= -0.3 and wide.high >= 0.3  # a seed drawn thrice solves all or none
    assert (narrow.seed_low, narrow.seed_high) == (0.0, 0.0) and wide.seed_low < -0.5 and wide.seed_high > 0.5


def test_only_seeds_with_every_task_count_and_a_run_without_one_has_no_difference():
    full = {t: [1] * 10 for t in TASKS}
    a = _rows("a", {1: full, 2: {"press": [0] * 10}})  # seed 2 lacks a task: left out
    b = _rows("b", {1: {t: [0] * 10 for t in TASKS}})
    found = paired_difference(a + b, "few_demo", "a", "b", 40.0, TASKS)
    assert found.seeds_a == 1 and found.difference == 1.0
    assert paired_difference(a + b, "few_demo", "a", "b", 20.0, TASKS) is None  # no rows at that mark
    assert paired_difference(_rows("a", {2: {"press": [0] * 10}}) + b, "few_demo", "a", "b", 40.0, TASKS) is None
    # only the episodes both faced: b evaluated 5 of a's 10 per task
    short = _rows("b", {1: {t: [0] * 5 for t in TASKS}})
    assert paired_difference(a + short, "few_demo", "a", "b", 40.0, TASKS).episodes == 10


def test_the_table_gives_each_pair_at_each_mark_in_points_and_is_deterministic():
    rows = (_rows("a", {1: {t: [1] * 10 for t in TASKS}}) + _rows("b", {1: {t: [1, 0] * 5 for t in TASKS}})
            + _rows("a", {1: {t: [0] * 10 for t in TASKS}}, mark=10.0))
    table = differences_markdown(rows, "few_demo", [("a", "b"), ("b", "a")], [10.0, 40.0], TASKS)
    assert "| a | b | 40 | 1 / 1 | 20 | +50.0 |" in table and "| b | a | 40 | 1 / 1 | 20 | -50.0 |" in table
    assert "| 10 |" not in table  # b has no rows at 10 minutes
    assert table == differences_markdown(rows, "few_demo", [("a", "b"), ("b", "a")], [10.0, 40.0], TASKS)
    assert differences_markdown(rows, "heldout", [("a", "b")], [40.0], TASKS) == ""


def test_the_seed_permutation_test_counts_every_split_of_the_pooled_seeds():
    # 3 against 3 seeds, fully separated: 2 of the C(6, 3) = 20 splits are as extreme (one-sided 0.05 cannot be
    # reached, the review's point); 5 against 5: 2 of 252
    assert permutation_p([1.0, 0.9, 0.8], [0.1, 0.2, 0.3]) == pytest.approx(2 / 20)
    assert permutation_p([0.9] * 5, [0.1] * 5) == pytest.approx(2 / 252)
    assert permutation_p([0.5, 0.6], [0.6, 0.5]) == 1.0  # no difference: every split is as extreme
    # brute force by hand for an unequal pair: a=[0.9, 0.5], b=[0.4]: splits {0.9,0.5}|{0.4} (diff 0.3),
    # {0.9,0.4}|{0.5} (0.15), {0.5,0.4}|{0.9} (-0.45): 2 of 3 at |diff| >= 0.3
    assert permutation_p([0.9, 0.5], [0.4]) == pytest.approx(2 / 3)
    with pytest.raises(ValueError, match="both groups"):
        permutation_p([], [0.1])


def test_a_difference_carries_the_permutation_and_bootstrap_p_values():
    def seeds(hit: dict[int, int]) -> dict[int, dict[str, list[int]]]:
        return {seed: {t: [h] * 10 for t in TASKS} for seed, h in hit.items()}

    rows = [*_rows("a", seeds(dict.fromkeys(range(1, 6), 1))), *_rows("b", seeds(dict.fromkeys(range(1, 6), 0)))]
    found = paired_difference(rows, "few_demo", "a", "b", 40.0, TASKS)
    assert found.p_permutation == pytest.approx(2 / 252) and found.p_bootstrap == 0.0
    same = paired_difference([*_rows("a", seeds({1: 1, 2: 0})), *_rows("b", seeds({1: 0, 2: 1}))], "few_demo", "a",
                             "b", 40.0, TASKS)
    assert same.difference == 0 and same.p_permutation == 1.0 and same.p_bootstrap == 1.0
    table = differences_markdown(rows, "few_demo", [("a", "b")], [40.0], TASKS)
    assert "| p, seed permutation | p, bootstrap |" in table and "| 0.008 | 0.000 |" in table
