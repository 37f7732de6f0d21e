"""The controller oracle (lerobot-pad-controller-oracle): PAD's pose-target controller driven by the poses
a perfect model would predict, in LeRobot's Meta-World env."""

from __future__ import annotations

from lerobot_pad.evaluation.controller_oracle import OracleEpisode, oracle_table, run_episode

TASK = "reach-v3"


def test_controller_following_the_experts_poses_solves_reach():
    """The controller, given the poses a perfect model would predict (the expert's own, frame_interval
    frames ahead), solves the task in LeRobot's Meta-World env."""
    episode = run_episode(TASK, seed=3, frame_interval=4, max_steps_per_target=50, max_replans=None)
    assert episode.expert_success and episode.oracle_success
    assert 1 <= episode.predictions <= episode.oracle_steps
    capped = run_episode(TASK, seed=3, frame_interval=4, max_steps_per_target=50, max_replans=1)
    assert capped.predictions == 1


def test_oracle_table_counts_successes_and_averages_steps():
    episodes = [OracleEpisode(True, 40, True, 60, 3), OracleEpisode(True, 50, False, 500, 20)]
    table = oracle_table([(TASK, episodes)], frame_interval=4, max_steps_per_target=50, max_replans=None)
    assert "4 frames ahead, at most 50 steps per target, unlimited predictions per episode" in table
    assert table.splitlines()[-1] == f"| {TASK} | 2 | 2 | 1 | 45 / 280 | 11.5 |"
