"""A robot-shaped dataset end to end: an SO-100-like recording (two cameras, 30 fps, 6 joints) trains
through lerobot-train with a horizon in seconds, imagines both cameras, is scored offline, and acts through
LeRobot's own robot inference step (`predict_action`, what lerobot-record / lerobot-rollout run) on a
stream of full-size SO-100 observations."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from lerobot_pad import PadPolicy
from lerobot_pad.datasets.so100_like import CAMERAS, JOINTS, SO100_REPO_ID, make_so100_like_dataset

BIN = Path(sys.executable).parent
TINY = ["--policy.type=pad", "--policy.model_size=tiny", "--policy.depth=2", "--policy.hidden_size=32",
        "--policy.num_heads=2", "--policy.image_size=16", "--policy.num_inference_steps=2",
        "--policy.device=cpu", "--policy.push_to_hub=false", "--num_workers=0", "--batch_size=4"]


def _run(cmd: list[str], cwd: Path) -> subprocess.CompletedProcess:
    from test_lerobot_cli import _env

    result = subprocess.run(cmd, check=False, cwd=cwd, env=_env(), capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, f"{' '.join(cmd)}\n--- stdout\n{result.stdout[-3000:]}\n--- stderr\n{result.stderr[-6000:]}"
    return result


@pytest.fixture(scope="module")
def so100_root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("data") / "so100_like"
    make_so100_like_dataset(root, episodes=3, length=30, height=24, width=32)
    return root


@pytest.fixture(scope="module")
def so100_checkpoint(so100_root, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("train") / "so100"
    _run([str(BIN / "lerobot-train"), *TINY, f"--dataset.repo_id={SO100_REPO_ID}", f"--dataset.root={so100_root}",
          "--policy.frame_interval_s=0.1", "--policy.n_action_steps=3", "--steps=3", "--save_freq=3",
          f"--output_dir={out}"], cwd=tmp_path_factory.mktemp("cwd"))
    return out / "checkpoints" / "last" / "pretrained_model"


def test_lerobot_train_sees_both_cameras_and_counts_seconds_at_30_fps(so100_checkpoint):
    config = json.loads((so100_checkpoint / "config.json").read_text())
    assert config["cameras"] == list(CAMERAS)
    assert (config["fps"], config["frame_interval"], config["action_horizon"]) == (30, 3, 9)  # 0.1 s at 30 fps
    policy = PadPolicy.from_pretrained(so100_checkpoint)
    assert policy.spec.cameras == 2 and policy.model.camera_embed.shape == (2, 32)


def test_imagined_frames_show_each_camera(so100_checkpoint, so100_root, tmp_path):
    out = tmp_path / "imagined"
    _run([str(BIN / "lerobot-pad-imagine"), f"--policy.path={so100_checkpoint}", f"--dataset.root={so100_root}",
          f"--dataset.repo_id={SO100_REPO_ID}", "--episode=1", f"--output_dir={out}", "--policy.num_inference_steps=2"],
         cwd=tmp_path)
    pictures = sorted(out.glob("*.png"))
    assert pictures, list(out.iterdir())
    height, width = np.asarray(Image.open(pictures[0])).shape[:2]
    # 2 rows of 128-px tiles; 4 columns (now + 3 imagined), each two cameras (256 px) wide, 4-px gaps
    assert (height, width) == (2 * 128 + 4, 4 * 256 + 3 * 4)


def test_evaluate_dataset_scores_the_robot_checkpoint(so100_checkpoint, so100_root, tmp_path):
    figures = tmp_path / "figures.json"
    _run([str(BIN / "lerobot-pad-evaluate-dataset"), f"--policy.path={so100_checkpoint}",
          f"--dataset.root={so100_root}", f"--dataset.repo_id={SO100_REPO_ID}", "--policy.num_inference_steps=2",
          "--max_frames=8", f"--json={figures}"], cwd=tmp_path)
    out = json.loads(figures.read_text())
    assert out["frames"] == 8 and len(out["image_mse"]) == 3 and np.isfinite(out["action_first_mae"])
    for camera in CAMERAS:  # each camera's figures beside the two side by side
        assert len(out[f"image_ratio/{camera}"]) == 3
    both = np.mean([out[f"image_mse/{camera}"] for camera in CAMERAS], axis=0)
    np.testing.assert_allclose(both, out["image_mse"], rtol=1e-5)


def test_the_robot_inference_step_gives_joint_actions_at_the_robot_rate(so100_checkpoint, so100_root):
    """LeRobot's own per-step inference (`predict_action`, as lerobot-record --policy.path and lerobot-rollout
    call it) on full-size SO-100 observations: two 480x640 cameras and 6 joints, as numpy arrays."""
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_pad.compat import predict_action

    policy = PadPolicy.from_pretrained(so100_checkpoint).eval()
    preprocessor, postprocessor = make_pre_post_processors(policy.config, pretrained_path=str(so100_checkpoint))
    stats = LeRobotDatasetMetadata(SO100_REPO_ID, root=so100_root).stats["action"]
    plans = []
    predict = policy.predict
    policy.predict = lambda *a, **k: plans.append(1) or predict(*a, **k)  # counts the denoisings
    rng = np.random.default_rng(0)
    actions = []
    policy.reset()
    for _ in range(7):  # 7 robot steps
        observation = {camera: rng.integers(0, 256, (480, 640, 3), dtype=np.uint8) for camera in CAMERAS}
        observation["observation.state"] = rng.uniform(-50, 50, len(JOINTS)).astype(np.float32)
        action = predict_action(observation, policy, torch.device("cpu"), preprocessor, postprocessor,
                                use_amp=False, task="pick up the red cube", robot_type="so100_follower")
        actions.append(torch.as_tensor(action).reshape(-1))
    actions = torch.stack(actions)
    assert actions.shape == (7, len(JOINTS)) and torch.isfinite(actions).all()
    # robot units: about the min-max range of the recorded joint commands (the sampler clips its clean
    # estimates to the normalised [-1, 1]; the solver's last step may go a little past)
    low, high = torch.as_tensor(stats["min"]).float(), torch.as_tensor(stats["max"]).float()
    margin = 0.05 * (high - low)
    assert ((actions >= low - margin) & (actions <= high + margin)).all()
    assert (actions.abs().max(0).values > 1.0).any(), "degrees, not the policy's [-1, 1]"
    assert len(plans) == 3  # n_action_steps=3: one plan at steps 1, 4 and 7
    # LeRobot 0.5+'s rollout reads the queue to time plans and drops it when the instruction changes
    assert policy.count_queued_actions() == 2
    policy.drop_queued_actions()
    assert policy.count_queued_actions() == 0
    predict_action(observation, policy, torch.device("cpu"), preprocessor, postprocessor, use_amp=False,
                   task="touch the green pad", robot_type="so100_follower")
    assert len(plans) == 4 and policy.count_queued_actions() == 2


def test_cache_latents_encodes_every_camera_in_one_pass(so100_root, tmp_path, monkeypatch):
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    from lerobot_pad.cli.cache_latents import cache_latents, parse
    from lerobot_pad.latents import training as training_latents
    from lerobot_pad.latents.training import TrainingLatents, open_latent_caches

    passes = []
    one_pass = training_latents.encode_dataset_frames

    def counted(meta, sinks, *args):
        passes.append(sorted(sinks))
        return one_pass(meta, sinks, *args)

    monkeypatch.setattr(training_latents, "encode_dataset_frames", counted)
    cache = tmp_path / "cache"
    flags = [f"--dataset.repo_id={SO100_REPO_ID}", f"--dataset.root={so100_root}", "--policy.type=pad",
             "--policy.image_size=16", "--policy.device=cpu", "--policy.push_to_hub=false"]
    meta = LeRobotDatasetMetadata(SO100_REPO_ID, root=so100_root)
    first = parse([*flags, f"--policy.latent_cache={cache}", f"--policy.cameras=[\"{CAMERAS[1]}\"]"])
    assert len(cache_latents(first)) == 1 and passes == [[CAMERAS[1]]]
    cfg = parse([*flags, f"--policy.latent_cache={cache}"])
    folders = cache_latents(cfg)
    assert len(folders) == 2 and all(folder.parent == cache for folder in folders)
    assert passes == [[CAMERAS[1]], [CAMERAS[0]]]  # each stored row decoded once per build, the built one kept
    fresh = parse([*flags, f"--policy.latent_cache={tmp_path / 'fresh'}"])
    cache_latents(fresh)
    assert passes[-1] == sorted(CAMERAS)  # both cameras, one pass
    assert [s.folder for s in open_latent_caches(cfg.policy, meta, dict.fromkeys(CAMERAS, _encoder(cfg)))
            .values()] == folders and len(passes) == 3  # all built: nothing decoded
    meta = LeRobotDatasetMetadata(SO100_REPO_ID, root=so100_root)
    policy = PadPolicy(cfg.policy, dataset_stats=meta.stats, dataset_meta=meta)
    latents = policy.inputs.latent_cache
    assert isinstance(latents, TrainingLatents)
    assert [latents._image_store(camera).folder for camera in CAMERAS] == folders  # training finds both


def _encoder(cfg):
    from lerobot_pad.model.image_encoders import load_image_encoder

    return load_image_encoder(cfg.policy.image_encoder, cfg.policy.vae, cfg.policy.image_size)
