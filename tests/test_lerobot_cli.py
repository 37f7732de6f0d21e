"""LeRobot's own CLIs find and run PAD: lerobot-train (plain, resumed, under accelerate with two CPU
processes) on a tiny LeRobotDataset the test writes, then the checkpoint is loaded and executed."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from lerobot_pad import PadPolicy
from lerobot_pad.datasets.toy import TOY_REPO_ID

BIN = Path(sys.executable).parent
TINY = [
    "--policy.type=pad",
    "--policy.model_size=tiny",
    "--policy.depth=2",
    "--policy.hidden_size=32",
    "--policy.num_heads=2",
    "--policy.image_size=16",
    "--policy.num_inference_steps=2",
    "--policy.loss_weight_ramp_steps=4",
    "--policy.loss_log_freq=3",
    "--policy.device=cpu",
    "--policy.push_to_hub=false",
    "--num_workers=0",
    "--batch_size=4",
    "--log_freq=1",
]


def _env() -> dict[str, str]:
    env = dict(os.environ, HF_HUB_OFFLINE="1", WANDB_MODE="disabled", TOKENIZERS_PARALLELISM="false")
    env.pop("PYTEST_CURRENT_TEST", None)
    return env


def _run(cmd: list[str], cwd: Path) -> subprocess.CompletedProcess:
    result = subprocess.run(cmd, check=False, cwd=cwd, env=_env(), capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, f"{' '.join(cmd)}\n--- stdout\n{result.stdout[-3000:]}\n--- stderr\n{result.stderr[-6000:]}"
    return result


def _dataset_batch(root: Path, policy: PadPolicy, pretrained: Path) -> dict:
    """One frame of the dataset, preprocessed by the checkpoint's own saved preprocessor."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.factory import make_pre_post_processors

    dataset = LeRobotDataset(TOY_REPO_ID, root=root)
    frame = dataset[3]
    preprocessor, postprocessor = make_pre_post_processors(policy.config, pretrained_path=str(pretrained))
    obs = {k: frame[k] for k in ("observation.image", "observation.state")}
    obs["task"] = frame["task"]
    return preprocessor(obs), postprocessor


@pytest.fixture(scope="module")
def trained_run(toy_dataset_root, tmp_path_factory):
    out = tmp_path_factory.mktemp("train") / "run"
    cmd = [str(BIN / "lerobot-train"), *TINY, f"--dataset.repo_id={TOY_REPO_ID}", f"--dataset.root={toy_dataset_root}",
           "--steps=6", "--save_freq=3", "--policy.ema_decay=0.9", f"--output_dir={out}"]
    result = _run(cmd, cwd=tmp_path_factory.mktemp("cwd"))
    return out, result


def test_lerobot_train_finds_pad_and_writes_a_loadable_checkpoint(trained_run, toy_dataset_root):
    out, result = trained_run
    # PAD's own per-modality log, written by the policy inside LeRobot's train loop every 3 steps
    import re

    logged = re.findall(r"PAD step (\d+), mean over 3 batches: image_loss ([\d.]+), pose_loss ([\d.]+)",
                        result.stdout + result.stderr)
    assert [step for step, *_ in logged] == ["3", "6"], logged
    assert all(0 < float(image) < 10 and 0 < float(pose) < 10 for _, image, pose in logged)
    pretrained = out / "checkpoints" / "last" / "pretrained_model"
    names = {p.name for p in pretrained.iterdir()}
    assert {"config.json", "model.safetensors", "train_config.json", "policy_preprocessor.json"} <= names
    assert (out / "checkpoints" / "000003").is_dir() and (out / "checkpoints" / "000006").is_dir()

    policy = PadPolicy.from_pretrained(pretrained)
    assert int(policy.optimizer_steps) == 6 and policy.config.hidden_size == 32
    assert int(policy.ema.n_averaged) == 6  # LeRobot's loop updated the weights' average after every step
    assert not torch.isnan(policy.state_stats.min).any()  # dataset stats reached the policy
    batch, postprocessor = _dataset_batch(toy_dataset_root, policy, pretrained)
    torch.manual_seed(0)
    action = postprocessor(policy.select_action(batch))
    assert action.shape == (1, 2) and torch.isfinite(action).all()


def test_lerobot_train_resume_keeps_the_step_count(trained_run, tmp_path):
    out, _ = trained_run
    resumed = tmp_path / "run"
    shutil.copytree(out, resumed, symlinks=True)  # "last" is a symlink LeRobot re-points
    config = resumed / "checkpoints" / "last" / "pretrained_model" / "train_config.json"
    _run([str(BIN / "lerobot-train"), f"--config_path={config}", "--resume=true", "--steps=9",
          f"--output_dir={resumed}"], cwd=tmp_path)
    policy = PadPolicy.from_pretrained(resumed / "checkpoints" / "last" / "pretrained_model")
    assert int(policy.optimizer_steps) == 9  # 6 before the resume + 3 after
    assert int(policy.ema.n_averaged) == 9  # the average was resumed, not restarted
    assert policy.loss_weights()[1] == pytest.approx(2.0)  # ramp over 4 steps reached its end value


def test_lerobot_train_under_accelerate_with_two_cpu_processes(toy_dataset_root, tmp_path):
    out = tmp_path / "ddp"
    # accelerate's DDP launcher is called --multi_gpu; with --policy.device=cpu it runs gloo on CPU processes.
    cmd = [str(BIN / "accelerate"), "launch", "--multi_gpu", "--num_processes=2", "--num_machines=1",
           "--mixed_precision=no", "--dynamo_backend=no", "-m", "lerobot.scripts.lerobot_train",
           *TINY, f"--dataset.repo_id={TOY_REPO_ID}", f"--dataset.root={toy_dataset_root}", "--steps=4",
           "--save_freq=4", f"--output_dir={out}"]
    result = _run(cmd, cwd=tmp_path)
    log = result.stdout + result.stderr
    assert "Effective batch size: 4 x 2 " in log  # two processes, one DDP model ("= 8", or "dp workers")
    policy = PadPolicy.from_pretrained(out / "checkpoints" / "last" / "pretrained_model")
    assert int(policy.optimizer_steps) == 4


def test_offline_prediction_quality_on_the_checkpoint(trained_run, toy_dataset_root):
    """lerobot_pad.evaluation.offline (lerobot-pad-evaluate-dataset): PAD's figures and its model-free
    baselines, the latter checked against the dataset directly."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_pad.evaluation import offline as module

    pretrained = trained_run[0] / "checkpoints" / "last" / "pretrained_model"
    result = module.prediction_quality(pretrained, toy_dataset_root, TOY_REPO_ID, episodes=[1], max_frames=100,
                                       batch_size=5, modes=True)

    policy = PadPolicy.from_pretrained(pretrained)
    c = policy.config
    plain = LeRobotDataset(TOY_REPO_ID, root=toy_dataset_root, episodes=[1])
    assert result["frames"] == plain.num_frames == 16
    actions = torch.stack([plain[i]["action"] for i in range(plain.num_frames)])
    mean = torch.as_tensor(plain.meta.stats["action"]["mean"]).float()
    assert result["mean_action_first_mae"] == pytest.approx((actions - mean).abs().mean().item(), rel=1e-5)
    # the image-blind baseline: the other episodes' action at the same frame index (clamped at their end)
    everything = LeRobotDataset(TOY_REPO_ID, root=toy_dataset_root)
    others = [
        torch.stack([everything[i]["action"] for i in range(len(everything)) if everything[i]["episode_index"] == e])
        for e in range(everything.meta.total_episodes) if e != 1
    ]
    assert others
    blind = torch.stack([torch.stack([o[min(i, len(o) - 1)] for o in others]).mean(0) for i in range(16)])
    assert result["same_frame_first_mae"] == pytest.approx((blind - actions).abs().mean().item(), rel=1e-5)
    assert result["same_frame_first_mae_per_dim"] == pytest.approx((blind - actions).abs().mean(0).tolist(), rel=1e-5)
    assert result["action_first_ratio_same_frame"] == pytest.approx(
        result["action_first_mae"] / result["same_frame_first_mae"])
    per_dim = result["action_first_mae_per_dim"]  # the dimensions' errors average to the first action's
    assert len(per_dim) == actions.shape[-1] and sum(per_dim) / len(per_dim) == pytest.approx(result["action_first_mae"])
    # copying the current frame: frame i vs frame i + interval * j (clamped at the episode's end, as LeRobot pads)
    from lerobot_pad.model.image_encoders import resize

    images = resize(torch.stack([plain[i]["observation.image"] for i in range(16)]), c.image_size)
    expected = [
        torch.stack([((images[i] - images[min(i + c.frame_interval * j, 15)]) ** 2).mean() for i in range(16)]).mean()
        for j in range(1, c.n_future_frames + 1)
    ]
    assert result["copy_current_mse"] == pytest.approx([e.item() for e in expected], rel=1e-4)
    assert len(result["image_mse"]) == c.n_future_frames and all(v > 0 for v in result["image_mse"])
    assert result["action_first_mae"] > 0 and result["action_first_ratio"] > 0
    # The other modes answer on the same frames against the same truths and baselines.
    assert len(result["forward_dynamics_image_ratio"]) == c.n_future_frames
    assert all(v > 0 for v in result["forward_dynamics_image_mse"]) and result["forward_dynamics_image_mse"] != result["image_mse"]
    assert result["inverse_dynamics_action_first_ratio"] == pytest.approx(
        result["inverse_dynamics_action_first_mae"] / result["mean_action_first_mae"]
    )
    text = module.report(result)
    assert "over 16 frames" in text and "inverse dynamics" in text and "forward dynamics" in text
    assert "at the same frame (image-blind)" in text


def test_offline_action_quality_of_a_diffusion_policy(toy_dataset_root, tmp_path):
    """The same offline action figures for a LeRobot diffusion-policy checkpoint (the baseline the README
    compares PAD with): same frames, same mean-action baseline, its first action checked by hand."""
    from lerobot.configs.types import FeatureType
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata
    from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig
    from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_pad.compat import dataset_to_policy_features
    from lerobot_pad.evaluation import offline as module

    meta = LeRobotDatasetMetadata(TOY_REPO_ID, root=toy_dataset_root)
    features = dataset_to_policy_features(meta.features)
    config = DiffusionConfig(
        input_features={k: f for k, f in features.items() if f.type is not FeatureType.ACTION},
        output_features={"action": features["action"]}, down_dims=(8, 16), n_groups=4,
        diffusion_step_embed_dim=8, spatial_softmax_num_keypoints=4, num_inference_steps=2, device="cpu",
        pretrained_backbone_weights=None, use_group_norm=True,  # LeRobot 0.4.4's defaults, explicit (0.5+ changed them)
        push_to_hub=False,
    )
    torch.manual_seed(0)
    checkpoint = tmp_path / "diffusion"
    DiffusionPolicy(config).save_pretrained(checkpoint)
    for processor in make_pre_post_processors(config, dataset_stats=meta.stats):
        processor.save_pretrained(checkpoint)

    result = module.diffusion_action_quality(checkpoint, toy_dataset_root, TOY_REPO_ID, episodes=[1],
                                             max_frames=100, batch_size=5)
    plain = LeRobotDataset(TOY_REPO_ID, root=toy_dataset_root, episodes=[1])
    assert result["frames"] == plain.num_frames == 16
    actions = torch.stack([plain[i]["action"] for i in range(16)])
    mean = torch.as_tensor(meta.stats["action"]["mean"]).float()
    assert result["mean_action_first_mae"] == pytest.approx((actions - mean).abs().mean().item(), rel=1e-5)
    # an untrained denoiser's actions are clipped noise: worse than the dataset's mean action
    assert result["action_first_ratio"] > 1
    assert result["same_frame_first_mae"] > 0 and result["action_first_ratio_same_frame"] > 0
    for who in ("action", "same_frame"):  # per dimension, averaging to the first action's error
        per_dim = result[f"{who}_first_mae_per_dim"]
        assert len(per_dim) == actions.shape[-1] and sum(per_dim) / len(per_dim) == pytest.approx(result[f"{who}_first_mae"])
    assert "image_mse" not in result and "first action MAE per action dimension" in module.report(result)


def test_load_policy_and_open_dataset_read_the_training_run(trained_run, toy_dataset_root):
    """lerobot_pad.loading: the policy and its saved processors from the checkpoint; the dataset with the
    policy's delta timestamps, its repo id read from the checkpoint's train_config.json."""
    from lerobot_pad.loading import load_policy, open_dataset, train_repo_id

    pretrained = trained_run[0] / "checkpoints" / "last" / "pretrained_model"
    policy, preprocessor, postprocessor = load_policy(pretrained, device="cpu")
    c = policy.config
    assert isinstance(policy, PadPolicy) and not policy.training and int(policy.optimizer_steps) == 6
    assert c.pretrained_path == pretrained and train_repo_id(pretrained) == TOY_REPO_ID
    dataset = open_dataset(c, toy_dataset_root, episodes=[2])
    assert dataset.repo_id == TOY_REPO_ID and dataset.num_frames == 16
    item = dataset[0]
    assert item[c.camera_key].shape[0] == c.n_future_frames + 1  # now and the k future frames
    batch = preprocessor({k: v[None] for k, v in item.items() if isinstance(v, torch.Tensor)} | {"task": [item["task"]]})
    torch.manual_seed(0)
    prediction = policy.predict(batch, num_inference_steps=1)  # the first action, unnormalised, in robot units
    assert postprocessor(prediction.poses[:, 0]).shape == (1, 2)
    with pytest.raises(ValueError, match="episode 9 does not exist: the dataset has 4 episodes"):
        open_dataset(c, toy_dataset_root, episodes=[9])


def test_evaluate_dataset_console_script(trained_run, toy_dataset_root, tmp_path):
    """lerobot-pad-evaluate-dataset: the figures printed and written as JSON, the dataset's repo id taken
    from the checkpoint when --dataset.repo_id is not given."""
    import json

    pretrained = trained_run[0] / "checkpoints" / "last" / "pretrained_model"
    figures = tmp_path / "figures" / "quality.json"
    result = _run([str(BIN / "lerobot-pad-evaluate-dataset"), "--policy.path", str(pretrained), "--dataset.root",
                   str(toy_dataset_root), "--dataset.episodes=[1]", "--max_frames", "4", "--batch_size", "4",
                   "--policy.num_inference_steps", "1", "--json", str(figures)], cwd=tmp_path)
    assert "over 4 frames" in result.stdout and "future frames MSE" in result.stdout
    written = json.loads(figures.read_text())
    assert written["frames"] == 4 and len(written["image_mse"]) == PadPolicy.from_pretrained(pretrained).config.n_future_frames


def test_evaluate_dataset_refuses_other_policy_types(toy_dataset_root, tmp_path):
    from lerobot.policies.act.configuration_act import ACTConfig

    from lerobot_pad.cli.evaluate_dataset import main

    ACTConfig(device="cpu", push_to_hub=False).save_pretrained(tmp_path / "act")
    with pytest.raises(SystemExit, match="'act' checkpoint: these figures measure 'pad' and 'diffusion'"):
        main(["--policy.path", str(tmp_path / "act"), "--dataset.root", str(toy_dataset_root)])


@pytest.mark.parametrize(("length", "count"), [(114, 64), (16, 100), (96, 96), (97, 96), (5, 1)])
def test_offline_figures_take_at_most_max_frames_spread_over_the_dataset(length, count):
    from lerobot_pad.evaluation.offline import evenly_spaced

    indices = evenly_spaced(length, count)
    assert len(indices) == min(length, count) == len(set(indices))  # was up to 2x max_frames (114 of 64)
    assert indices[0] == 0 and max(indices) < length and indices == sorted(indices)
