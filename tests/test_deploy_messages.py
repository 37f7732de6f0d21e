"""What a robot user runs into, said plainly: horizons reaching past the episodes, the frame counts in use,
a truncated model.safetensors, and the torch.compile note."""

from __future__ import annotations

import logging
from types import SimpleNamespace

import pytest
from conftest import dataset_meta_like, tiny_config

from lerobot_pad import PadPolicy


def test_horizons_longer_than_the_episodes_are_named_in_frames_and_seconds(caplog):
    config = tiny_config(frame_interval_s=1.0, action_horizon_s=3.0, n_future_frames=2, n_action_steps=4,
                         latent_cache="off", fps=30)
    with caplog.at_level(logging.INFO):
        config.check_episode_lengths([60, 60, 75])  # 2 s episodes at 30 fps; a sample spans 3 s of actions
    assert "a training sample spans 90 frames" in caplog.text
    assert "3 of the dataset's 3 episodes are 89 frames or shorter (the shortest 60, 2 s)" in caplog.text
    assert "frames every 30 (1 s)" in caplog.text and "90 actions per plan (3 s)" in caplog.text
    caplog.clear()
    config.check_episode_lengths([200])
    assert "past the episode's end" not in caplog.text


def test_building_on_a_dataset_logs_the_counts_in_use_and_checks_its_episodes(caplog):
    meta = dataset_meta_like("local/short", 4, 3, -1.0, 1.0)
    meta.episodes = {"length": [6, 20]}  # what LeRobotDatasetMetadata.episodes answers
    config = tiny_config(frame_interval_s=0.2, n_future_frames=2, latent_cache="off", fps=None)
    config.fps = 10.0  # latent_cache="off" needs the rate up front
    with caplog.at_level(logging.INFO):
        PadPolicy(config, dataset_meta=meta)
    assert "PAD at 10 fps: k=2 frames every 2 (0.2 s), so 4 (0.4 s) ahead; 4 actions per plan (0.4 s)" in caplog.text
    assert "past the episode's end" not in caplog.text  # 6 frames hold a 5-frame sample
    meta.episodes = {"length": [4, 20]}
    with caplog.at_level(logging.INFO):
        PadPolicy(tiny_config(frame_interval_s=0.2, n_future_frames=2, latent_cache="off", fps=10.0), dataset_meta=meta)
    assert "1 of the dataset's 2 episodes are 4 frames or shorter (the shortest 4, 0.4 s)" in caplog.text


def test_a_truncated_model_safetensors_names_the_file(make_policy, tmp_path):
    make_policy().save_pretrained(tmp_path)
    weights = tmp_path / "model.safetensors"
    weights.write_bytes(weights.read_bytes()[:100])
    with pytest.raises(ValueError, match=r"model\.safetensors \(100 bytes\) is not a readable safetensors file.*truncated"):
        PadPolicy.from_pretrained(tmp_path)


def test_the_episode_lengths_of_a_stand_in_metadata_are_unknown():
    from lerobot_pad.modeling_pad import _episode_lengths

    assert _episode_lengths(SimpleNamespace()) == [] and _episode_lengths(SimpleNamespace(episodes={"x": 1})) == []
    assert _episode_lengths(SimpleNamespace(episodes={"length": [3, 4]})) == [3, 4]
