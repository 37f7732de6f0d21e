"""Fine-tuning a checkpoint on another dataset: its statistics, the loss ramp, new pose layers (the
paper's adaptation stage), both through PadPolicy.from_pretrained and through `lerobot-train
--policy.path=...` on a second LeRobotDataset."""

from __future__ import annotations

import logging
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import dataset_meta_like, observation, randomize, tiny_config, tiny_features

from lerobot_pad import PadPolicy
from lerobot_pad.datasets.toy import TOY_REPO_ID

BIN = Path(sys.executable).parent


def _pretrained(tmp_path, steps: int = 7, **overrides) -> tuple[PadPolicy, Path]:
    meta = dataset_meta_like("robot/a", 4, 3, -1.0, 1.0)
    policy = randomize(PadPolicy(tiny_config(**overrides), dataset_stats=meta.stats, dataset_meta=meta))
    for _ in range(steps):
        policy.update()
    policy.save_pretrained(tmp_path)
    return policy, tmp_path


def test_fine_tuning_uses_the_new_statistics_and_restarts_the_ramp(tmp_path):
    """Bug: fine-tuning kept the old dataset's statistics and step count from model.safetensors while
    LeRobot's normaliser switched to the new statistics."""
    _, path = _pretrained(tmp_path)
    new = dataset_meta_like("robot/b", 4, 3, -5.0, 3.0)
    tuned = PadPolicy.from_pretrained(path, dataset_stats=new.stats, dataset_meta=new)
    torch.testing.assert_close(tuned.state_stats.min, torch.full((4,), -5.0))
    torch.testing.assert_close(tuned.action_stats.max, torch.full((3,), 3.0))
    # The controller's maps use the new statistics: -1 (normalised min) is the new min in robot units.
    torch.testing.assert_close(tuned.unnormalize_state(-torch.ones(1, 4)), torch.full((1, 4), -5.0))
    assert int(tuned.optimizer_steps) == 0  # the paper restarts the ramp for adaptation

    # Resuming, or continuing on the same dataset, keeps the step count; so does the opt-out.
    same = dataset_meta_like("robot/a", 4, 3, -1.0, 1.0)
    assert int(PadPolicy.from_pretrained(path, dataset_stats=same.stats, dataset_meta=same).optimizer_steps) == 7
    _, kept = _pretrained(tmp_path / "kept", restart_loss_ramp_on_new_dataset=False)
    assert int(PadPolicy.from_pretrained(kept, dataset_stats=new.stats, dataset_meta=new).optimizer_steps) == 7

    # Evaluation (no dataset): the checkpoint's own statistics and steps.
    evaluated = PadPolicy.from_pretrained(path)
    torch.testing.assert_close(evaluated.state_stats.min, -torch.ones(4))
    assert int(evaluated.optimizer_steps) == 7


def test_adapting_to_another_state_size_loads_what_fits_and_initialises_the_pose_layers(tmp_path, caplog):
    """Stage 2 of the paper: a checkpoint of another robot (here state 4 / action 3 -> state 6 / action 5)."""
    stage1, path = _pretrained(tmp_path)
    robot = dataset_meta_like("robot/c", 6, 5, -2.0, 2.0)
    with caplog.at_level(logging.INFO):
        stage2 = PadPolicy.from_pretrained(path, dataset_stats=robot.stats, dataset_meta=robot)
    assert stage2.config.state_dim == 6 and stage2.config.action_dim == 5
    old, new = stage1.model.state_dict(), stage2.model.state_dict()
    loaded = ("image_embed.proj.weight", "blocks.0.attn.qkv.weight", "text_proj.weight", "image_head.linear.weight",
              "pose_embed.2.weight")  # the pose MLP's second layer is D x D: it fits
    for name in loaded:
        torch.testing.assert_close(new[name], old[name])  # loaded as they are
    assert new["pose_embed.0.weight"].shape != old["pose_embed.0.weight"].shape
    assert new["pose_head.linear.weight"].abs().max() == 0  # the new head: DiT's zero init
    line = next(r.getMessage() for r in caplog.records if "PAD fine-tuning" in r.getMessage())
    assert "initialised" in line and "model.pose_embed.0" in line and "model.pose_head.linear" in line
    assert "image_embed" not in line
    assert stage2.select_action(observation(stage2.config)).shape == (2, 5)

    # Without a dataset (evaluation on the other robot) the same checkpoint is refused, naming the shapes.
    from lerobot.configs.policies import PreTrainedConfig

    config = PreTrainedConfig.from_pretrained(path)
    config.input_features, config.output_features = tiny_features(state_dim=6, action_dim=5)
    with pytest.raises(ValueError, match=r"does not fit.*fine-tune it"):
        PadPolicy.from_pretrained(path, config=config)


def _write_dataset(root: Path, repo_id: str, state_dim: int, action_dim: int, scale: float) -> None:
    """A small LeRobotDataset of another robot: 2 episodes of 20 frames, random poses of size `scale`."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    features = {
        "observation.image": {"dtype": "image", "shape": (32, 32, 3), "names": ["height", "width", "channels"]},
        "observation.state": {"dtype": "float32", "shape": (state_dim,), "names": None},
        "action": {"dtype": "float32", "shape": (action_dim,), "names": None},
    }
    dataset = LeRobotDataset.create(repo_id, fps=10, features=features, root=root, use_videos=False)
    rng = np.random.default_rng(0)
    for _ in range(2):
        for _ in range(20):
            dataset.add_frame({
                "observation.image": rng.integers(0, 255, (32, 32, 3), dtype=np.uint8),
                "observation.state": (rng.standard_normal(state_dim) * scale).astype(np.float32),
                "action": (rng.standard_normal(action_dim) * scale).astype(np.float32),
                "task": "push the block",
            })
        dataset.save_episode()
    dataset.finalize()


def _train(args: list[str], cwd: Path) -> str:
    env = dict(os.environ, HF_HUB_OFFLINE="1", WANDB_MODE="disabled", TOKENIZERS_PARALLELISM="false")
    env.pop("PYTEST_CURRENT_TEST", None)
    cmd = [str(BIN / "lerobot-train"), "--num_workers=0", "--batch_size=4", "--log_freq=1", *args]
    result = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=600, check=False)
    assert result.returncode == 0, f"{' '.join(cmd)}\n{result.stdout[-2000:]}\n{result.stderr[-5000:]}"
    return result.stdout + result.stderr


def test_lerobot_train_fine_tunes_on_a_second_dataset(toy_dataset_root, tmp_path):
    """lerobot-train --policy.path=<checkpoint> on another robot's dataset, unchanged LeRobot: the new
    dataset's statistics, the ramp restarted, the image weights loaded, the pose layers new."""
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    stage1 = tmp_path / "stage1"
    _train([
        "--policy.type=pad", "--policy.depth=2", "--policy.hidden_size=32", "--policy.num_heads=2",
        "--policy.image_size=16", "--policy.num_inference_steps=2", "--policy.device=cpu",
        "--policy.push_to_hub=false", f"--dataset.repo_id={TOY_REPO_ID}", f"--dataset.root={toy_dataset_root}",
        "--steps=3", "--save_freq=3", f"--output_dir={stage1}",
    ], cwd=tmp_path)
    checkpoint = stage1 / "checkpoints" / "last" / "pretrained_model"
    second = tmp_path / "robot_b"
    _write_dataset(second, "local/robot_b", state_dim=3, action_dim=3, scale=4.0)
    log = _train([
        f"--policy.path={checkpoint}", "--policy.optimizer_lr=0", "--dataset.repo_id=local/robot_b",
        f"--dataset.root={second}", "--steps=2", "--save_freq=2", f"--output_dir={tmp_path / 'stage2'}",
    ], cwd=tmp_path)
    assert "PAD fine-tuning" in log and "another dataset than the checkpoint's" in log

    before = PadPolicy.from_pretrained(checkpoint)
    after = PadPolicy.from_pretrained(tmp_path / "stage2" / "checkpoints" / "last" / "pretrained_model")
    stats = LeRobotDatasetMetadata("local/robot_b", root=second).stats
    torch.testing.assert_close(after.state_stats.min, torch.as_tensor(stats["observation.state"]["min"]).float())
    torch.testing.assert_close(after.action_stats.max, torch.as_tensor(stats["action"]["max"]).float())
    assert int(before.optimizer_steps) == 3 and int(after.optimizer_steps) == 2  # restarted, then 2 steps
    assert after.config.state_dim == 3 and after.config.action_dim == 3
    # lr 0: what was loaded is still the stage-1 weight; the new pose layers are still their zero init.
    torch.testing.assert_close(after.model.image_embed.proj.weight, before.model.image_embed.proj.weight)
    assert after.model.pose_head.linear.weight.abs().max() == 0


def test_lerobot_train_fine_tunes_an_imported_dit_folder(tmp_path):
    """lerobot-pad-import-checkpoint --format dit -> lerobot-train --policy.path=<folder>, unchanged LeRobot:
    the DiT blocks reach the trained checkpoint (lr 0), the dataset's statistics replace the missing ones."""
    from test_import_checkpoint import _tiny_dit_file

    from lerobot_pad.convert.importer import FeatureDefaults, import_checkpoint

    data = tmp_path / "robot"
    _write_dataset(data, "local/robot", state_dim=4, action_dim=4, scale=1.0)
    folder = tmp_path / "pad_from_dit"
    import_checkpoint("dit", _tiny_dit_file(tmp_path), folder,
                      ["--policy.num_heads=2", "--policy.n_future_frames=2", "--policy.num_inference_steps=2"],
                      features=FeatureDefaults(image_shape=(3, 32, 32)))
    log = _train([
        f"--policy.path={folder}", "--policy.optimizer_lr=0", "--dataset.repo_id=local/robot",
        f"--dataset.root={data}", "--steps=2", "--save_freq=2", f"--output_dir={tmp_path / 'tuned'}",
    ], cwd=tmp_path)
    assert "PAD fine-tuning" in log
    imported = PadPolicy.from_pretrained(folder)
    tuned = PadPolicy.from_pretrained(tmp_path / "tuned" / "checkpoints" / "last" / "pretrained_model")
    for key in ("blocks.1.attn.qkv.weight", "image_embed.proj.weight", "t_embed.mlp.0.weight"):
        torch.testing.assert_close(tuned.model.state_dict()[key], imported.model.state_dict()[key])
    assert torch.isfinite(tuned.action_stats.min).all() and int(tuned.optimizer_steps) == 2
