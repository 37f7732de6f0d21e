"""lerobot-eval runs a PAD checkpoint unchanged on LeRobot's Meta-World env (one episode), with both
executors: predicted actions from a queue, and predicted poses followed by the pose-target controller."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from conftest import tiny_config
from lerobot.configs.types import FeatureType, PolicyFeature

from lerobot_pad import PadPolicy
from lerobot_pad.processor_pad import make_pad_pre_post_processors

SHORT_EVAL = Path(__file__).with_name("lerobot_eval_short.py")


def metaworld_checkpoint(path: Path, **overrides) -> Path:
    """A tiny untrained PAD checkpoint with the features of lerobot/metaworld_mt50 and plausible stats."""
    inputs = {
        "observation.image": PolicyFeature(FeatureType.VISUAL, (3, 480, 480)),
        "observation.state": PolicyFeature(FeatureType.STATE, (4,)),
    }
    outputs = {"action": PolicyFeature(FeatureType.ACTION, (4,))}
    config = tiny_config(input_features=inputs, output_features=outputs, n_future_frames=3, frame_interval=4,
                         num_inference_steps=2, **overrides)
    stats = {
        "observation.state": {"min": torch.tensor([-0.5, 0.3, 0.0, 0.0]), "max": torch.tensor([0.5, 0.9, 0.3, 1.0]),
                              "mean": torch.tensor([0.0, 0.6, 0.15, 0.5]), "std": torch.tensor([0.2, 0.2, 0.1, 0.3])},
        "action": {"min": -torch.ones(4), "max": torch.ones(4), "mean": torch.zeros(4), "std": torch.ones(4)},
    }
    policy = PadPolicy(config, dataset_stats=stats)
    policy.save_pretrained(path)
    pre, post = make_pad_pre_post_processors(config, dataset_stats=stats)
    pre.save_pretrained(path)
    post.save_pretrained(path)
    return path


@pytest.mark.parametrize(
    "overrides",
    [dict(n_action_steps=4), dict(pose_target="state", executor="pose_controller")],
    ids=["action_queue", "pose_controller"],
)
def test_lerobot_eval_one_metaworld_episode(tmp_path, overrides):
    checkpoint = metaworld_checkpoint(tmp_path / "ckpt", **overrides)
    out = tmp_path / "eval"
    # lerobot-eval's own main(), with episodes cut to 60 steps (a full one is 500 renders: minutes here)
    cmd = [sys.executable, str(SHORT_EVAL), f"--policy.path={checkpoint}", "--policy.device=cpu", "--env.type=metaworld",
           "--env.task=reach-v3", "--eval.n_episodes=1", "--eval.batch_size=1", f"--output_dir={out}"]
    env = dict(os.environ, HF_HUB_OFFLINE="1", MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"), MAX_STEPS="60")
    result = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=900)
    assert result.returncode == 0, result.stderr[-5000:]
    info = json.loads((out / "eval_info.json").read_text())
    assert info["overall"]["n_episodes"] == 1
    # The episode ran its 60 steps with PAD acting: the video has a frame per step, and the arm moved.
    import imageio.v3 as iio

    (video,) = list((out / "videos").rglob("*.mp4"))
    frames = iio.imread(video)
    assert len(frames) >= 60
    assert abs(frames[0].astype(float) - frames[-1].astype(float)).mean() > 1.0

    # the suite table of lerobot-pad-eval-suite reads the same eval_info.json
    table = tmp_path / "table"
    suite = Path(sys.executable).with_name("lerobot-pad-eval-suite")
    subprocess.run([str(suite), "table", "--results", f"PAD={out}", "--output_dir", str(table)],
                   check=True, capture_output=True, text=True, timeout=300)
    md = (table / "success.md").read_text()
    assert "| reach-v3 | 1 |" in md and "**average**" in md
    assert (table / "success.csv").read_text().startswith("task,episodes,PAD")
    assert (table / "success.png").stat().st_size > 1000

    if "n_action_steps" in overrides:  # lerobot-pad-eval: the same episode, without its video
        fast = tmp_path / "eval_no_video"
        result = subprocess.run([*cmd[:-1], f"--output_dir={fast}", "--max_episodes_rendered=0"], env=env,
                                capture_output=True, text=True, timeout=900)
        assert result.returncode == 0, result.stderr[-5000:]
        metrics = lambda d: json.loads((d / "eval_info.json").read_text())["per_task"][0]["metrics"]  # noqa: E731
        assert metrics(fast)["sum_rewards"] == metrics(out)["sum_rewards"]  # same seeds, same actions
        assert metrics(fast)["max_rewards"] == metrics(out)["max_rewards"]
        assert not list(fast.rglob("*.mp4")) and metrics(fast)["video_paths"] == []


def test_the_render_flag_is_taken_out_of_lerobot_eval_flags():
    from lerobot_pad.cli.eval import take_render_flag

    assert take_render_flag(["--env.type=metaworld", "--max_episodes_rendered=3", "--seed=1"]) == (
        3, ["--env.type=metaworld", "--seed=1"])
    assert take_render_flag(["--max_episodes_rendered", "2"]) == (2, [])
    assert take_render_flag(["--eval.n_episodes=5"]) == (0, ["--eval.n_episodes=5"])
    with pytest.raises(SystemExit, match="takes a number of episodes"):
        take_render_flag(["--max_episodes_rendered=all"])


def test_the_suite_evaluates_with_lerobot_pad_eval(monkeypatch, tmp_path):
    """lerobot-pad-eval-suite run: lerobot-eval as lerobot-pad-eval (no videos), its flags passed on."""
    from lerobot_pad.evaluation import suite

    ran = []
    monkeypatch.setattr(suite.subprocess, "run", lambda cmd, check: ran.append(cmd))
    out = suite.run_lerobot_eval("ckpt", "reach-v3", 5, 1, tmp_path, ["--max_episodes_rendered=2", "--seed=7"])
    (cmd,) = ran
    assert out == tmp_path
    assert Path(cmd[0]).name == "lerobot-pad-eval" and Path(cmd[0]).exists()  # installed next to this Python
    assert cmd[1:] == ["--policy.path=ckpt", "--env.type=metaworld", "--env.task=reach-v3", "--eval.n_episodes=5",
                       "--eval.batch_size=1", f"--output_dir={tmp_path}", "--max_episodes_rendered=2", "--seed=7"]
