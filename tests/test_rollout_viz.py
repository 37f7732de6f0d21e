"""lerobot-pad-imagine: the rollout mode (a tiny Meta-World PAD checkpoint in LeRobot's env, episodes cut
short) and the CLI's two modes."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest
import torch
from conftest import tiny_config
from lerobot.configs.types import FeatureType, PolicyFeature
from PIL import Image
from test_lerobot_eval import SHORT_EVAL, metaworld_checkpoint

from lerobot_pad import PadPolicy
from lerobot_pad.cli.imagine import main
from lerobot_pad.datasets.toy import TOY_REPO_ID
from lerobot_pad.processor_pad import make_pad_pre_post_processors
from lerobot_pad.viz.drawing import SEPARATOR
from lerobot_pad.viz.rollout import RolloutSettingsError, imagine_rollout

STEPS, K, INTERVAL, N_ACTION_STEPS, TILE = 20, 3, 4, 4, 128
SEED = 1000


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory) -> Path:
    # n_future_frames=3, frame_interval=4, num_inference_steps=2; replans every 4 steps
    return metaworld_checkpoint(tmp_path_factory.mktemp("ckpt") / "pretrained_model", n_action_steps=N_ACTION_STEPS)


@pytest.fixture(scope="module")
def rollout(checkpoint, tmp_path_factory):
    out = tmp_path_factory.mktemp("imagined")
    results = imagine_rollout(checkpoint, "reach-v3", n_episodes=1, output_dir=out, seed=SEED, max_steps=STEPS)
    return out, results


def _tile(image: np.ndarray, row: int, column: int) -> np.ndarray:
    step = TILE + SEPARATOR
    return image[row * step : row * step + TILE, column * step : column * step + TILE].astype(int)


def test_rollout_writes_a_video_of_env_and_imagined_frames_and_grids_at_replans(rollout):
    out, results = rollout
    assert len(results) == 1
    episode = results[0]
    assert (episode.task, episode.episode, episode.seed) == ("reach-v3", 0, SEED)
    assert episode.steps == STEPS and isinstance(episode.success, bool) and not episode.success  # untrained
    assert np.isfinite(episode.sum_reward)
    assert episode.replans == STEPS // N_ACTION_STEPS

    # one video frame per env step: the env frame, then the k imagined frames
    assert episode.video == out / "reach-v3" / "episode_0000.mp4"
    frames = iio.imread(episode.video)
    assert frames.shape == (STEPS, TILE, (K + 1) * TILE + K * SEPARATOR, 3)
    # imagined tiles are held until the next replan (mp4 is lossy: compare with a tolerance)
    imagined = frames[:, :, TILE + SEPARATOR :].astype(int)
    held = np.abs(imagined[5] - imagined[4]).mean()
    replanned = np.abs(imagined[8] - imagined[7]).mean()
    assert held < 5 < replanned, (held, replanned)

    # a PNG grid per replan: current | k imagined, and below the frames the env reached 4, 8, 12 steps later
    assert [p.name for p in episode.grids] == [f"episode_0000_step_{s:05d}.png" for s in range(0, STEPS, 4)]
    grids = {s: np.asarray(Image.open(p)) for s, p in zip(range(0, STEPS, 4), episode.grids, strict=True)}
    assert all(g.shape == (2 * TILE + SEPARATOR, (K + 1) * TILE + K * SEPARATOR, 3) for g in grids.values())
    for j in range(1, K + 1):  # the true future of step 0 is the current frame of steps 4, 8, 12
        assert np.array_equal(_tile(grids[0], 1, j), _tile(grids[4 * j], 0, 0))
    assert (_tile(grids[16], 1, 1) == 200).all()  # step 20 was never reached: grey
    assert not (_tile(grids[16], 0, 0) == 200).all()
    # the video's env frames are those of the grids
    assert np.abs(frames[8, :, :TILE].astype(int) - _tile(grids[8], 0, 0)).mean() < 5
    assert not list(out.rglob("*.tmp*"))  # written atomically


def test_rollout_is_the_episode_lerobot_eval_runs(checkpoint, tmp_path):
    """Same seed, same observation path: lerobot-eval's own run of the checkpoint gets the same rewards."""
    steps = 6  # lerobot-eval also renders every step for its video: keep it short
    results = imagine_rollout(checkpoint, "reach-v3", output_dir=tmp_path / "imagined", seed=SEED, max_steps=steps)
    out = tmp_path / "eval"
    cmd = [sys.executable, str(SHORT_EVAL), f"--policy.path={checkpoint}", "--policy.device=cpu", "--env.type=metaworld",
           "--env.task=reach-v3", "--eval.n_episodes=1", "--eval.batch_size=1", f"--seed={SEED}", f"--output_dir={out}"]
    env = dict(os.environ, HF_HUB_OFFLINE="1", MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"), MAX_STEPS=str(steps))
    result = subprocess.run(cmd, check=False, env=env, capture_output=True, text=True, timeout=900)
    assert result.returncode == 0, result.stderr[-5000:]
    info = json.loads((out / "eval_info.json").read_text())["overall"]
    assert info["avg_sum_reward"] == pytest.approx(results[0].sum_reward, rel=1e-9)
    assert info["pc_success"] == 100.0 * results[0].success


def test_cli_rollout_mode(checkpoint, tmp_path, capsys):
    main(["--policy.path", str(checkpoint), "--env.type=metaworld", "--env.task=reach-v3", "--eval.n_episodes", "2",
          "--max_steps", "2", "--tile", "64", "--output_dir", str(tmp_path)])
    printed = capsys.readouterr().out
    assert "reach-v3 episode 0 (seed 1000): success=False, steps=2" in printed
    assert "reach-v3 episode 1 (seed 1001)" in printed and "0/2 successful" in printed
    for episode in (0, 1):
        assert iio.imread(tmp_path / "reach-v3" / f"episode_{episode:04d}.mp4").shape == (2, 64, 4 * 64 + 12, 3)
        assert (tmp_path / "reach-v3" / f"episode_{episode:04d}_step_00000.png").is_file()


def test_rollout_shows_the_env_in_the_demos_scene_and_frame_size(checkpoint, rollout, tmp_path):
    """--scene and --image_size: the env frame the policy acts on is rendered in that scene and resized to
    that side before the policy sees it, as under lerobot-pad-eval's flags of the same names."""

    def first_frame(*flags: str) -> np.ndarray:
        out = tmp_path / "_".join(flags)
        main(["--policy.path", str(checkpoint), "--env.task=reach-v3", "--max_steps", "1", *flags,
              "--output_dir", str(out)])
        return _tile(np.asarray(Image.open(out / "reach-v3" / "episode_0000_step_00000.png")), 0, 0)

    default = _tile(np.asarray(Image.open(rollout[1][0].grids[0])), 0, 0)
    fast, fast_small = first_frame("--scene", "fast"), first_frame("--scene", "fast", "--image_size", "24")
    assert np.abs(fast - default).mean() > 1.0  # no shadows, no multisampling: another picture
    assert np.abs(fast_small - fast).mean() > 1.0  # the 24 px frame, scaled up to the tile: blurred
    assert np.abs(fast_small - default).mean() > 1.0


@pytest.mark.parametrize(
    ("args", "message"),
    [
        ([], "give exactly one of --dataset.root"),
        (["--dataset.root", "data", "--env.task=reach-v3"], "not both"),
        (["--env.task=reach-v3", "--episode", "3"], "--episode cannot be used with --env.task"),
        (["--dataset.root", "data", "--max_steps", "5"], "--max_steps cannot be used with --dataset.root"),
        (["--dataset.root", "data", "--eval.n_episodes", "2"], "--eval.n_episodes cannot be used with --dataset.root"),
        (["--env.task=reach-v2"], "use 'reach-v3'"),
        (["--env.task=reach-v3", "--max_steps", "0"], "max_steps must be at least 1"),
        (["--env.task=reach-v3", "--scene", "dark"], "scene must be one of default, fast"),
        (["--env.task=reach-v3", "--image_size", "0"], "image_size must be at least 1"),
        (["--dataset.root", "data", "--scene", "fast"], "--scene cannot be used with --dataset.root"),
    ],
    ids=["neither", "both", "dataset-flag-in-rollout", "rollout-flag-in-dataset", "rollout-episodes-in-dataset",
         "unknown-task", "bad-max-steps", "bad-scene", "bad-image-size", "rollout-scene-in-dataset"],
)
def test_cli_rejects_a_wrong_mode_with_a_clear_message(args, message, tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["--policy.path", str(tmp_path), *args])
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err


def test_rollout_rejects_a_folder_that_is_no_checkpoint(tmp_path):
    with pytest.raises(RolloutSettingsError, match="no config.json"):
        imagine_rollout(tmp_path, "reach-v3")


def _toy_checkpoint(tmp_path, **overrides):
    """A tiny PAD checkpoint folder (weights + processors) for the toy dataset's features."""
    inputs = {
        "observation.image": PolicyFeature(FeatureType.VISUAL, (3, 32, 32)),
        "observation.state": PolicyFeature(FeatureType.STATE, (2,)),
    }
    outputs = {"action": PolicyFeature(FeatureType.ACTION, (2,))}
    config = tiny_config(input_features=inputs, output_features=outputs, **overrides)
    one = {"min": -torch.ones(2), "max": torch.ones(2), "mean": torch.zeros(2), "std": torch.ones(2)}
    stats = {"observation.state": one, "action": one}
    checkpoint = tmp_path / "ckpt"
    PadPolicy(config, dataset_stats=stats).save_pretrained(checkpoint)
    for processor in make_pad_pre_post_processors(config, dataset_stats=stats):
        processor.save_pretrained(checkpoint)
    return checkpoint, config


def test_cli_dataset_mode(toy_dataset_root, tmp_path, capsys):
    """--dataset.root still gives the dataset pictures: current | imagined, true futures below; an MP4."""
    checkpoint, _ = _toy_checkpoint(tmp_path)  # k=2, interval 2

    out = tmp_path / "imagined"
    main(["--policy.path", str(checkpoint), "--dataset.root", str(toy_dataset_root), "--dataset.repo_id", TOY_REPO_ID,
          "--episode", "1", "--policy.num_inference_steps", "2", "--output_dir", str(out)])
    assert "imagined futures: 4 PNG grids" in capsys.readouterr().out  # 16 frames, one picture every k*interval
    pngs = sorted(out.glob("episode_0001_frame_*.png"))
    assert [p.name for p in pngs] == [f"episode_0001_frame_{i:05d}.png" for i in (0, 4, 8, 12)]
    assert np.asarray(Image.open(pngs[0])).shape == (2 * 128 + SEPARATOR, 3 * 128 + 2 * SEPARATOR, 3)
    assert iio.imread(out / "episode_0001.mp4").shape[0] == 4


def test_cli_dataset_mode_imagines_the_episodes_own_actions(toy_dataset_root, tmp_path, capsys, monkeypatch):
    """--mode forward_dynamics: the imagined row is predicted from the episode's own action chunks."""
    checkpoint, config = _toy_checkpoint(tmp_path, noise_levels="independent")
    calls = []
    original = PadPolicy.predict

    def recording(self, batch, num_inference_steps=None, mode="policy"):
        prediction = original(self, batch, num_inference_steps, mode)
        calls.append((mode, batch["action"].clone(), prediction.poses.clone()))
        return prediction

    monkeypatch.setattr(PadPolicy, "predict", recording)
    out = tmp_path / "imagined"
    main(["--policy.path", str(checkpoint), "--dataset.root", str(toy_dataset_root), "--dataset.repo_id", TOY_REPO_ID,
          "--episode", "1", "--policy.num_inference_steps", "2", "--output_dir", str(out),
          "--mode", "forward_dynamics"])
    assert "imagined futures: 4 PNG grids" in capsys.readouterr().out
    assert [mode for mode, _, _ in calls] == ["forward_dynamics"] * 4
    for _, actions, poses in calls:  # the episode's actions were given, and kept
        assert actions.shape == (1, config.action_horizon, 2) and torch.equal(poses, actions)
    with pytest.raises(SystemExit):
        main(["--policy.path", str(checkpoint), "--env.task=reach-v3", "--mode", "forward_dynamics"])
