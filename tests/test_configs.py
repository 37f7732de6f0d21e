"""The train configs in configs/ parse as LeRobot train configs, build the policies they promise and
take `--policy.*` overrides for their variants."""

from __future__ import annotations

from pathlib import Path

import draccus
import pytest
import torch
from lerobot.configs.train import TrainPipelineConfig

from lerobot_pad import PadConfig, PadPolicy
from lerobot_pad.model.dit import JointDiT

CONFIGS = Path(__file__).parents[1] / "configs"


def parse(name: str, *overrides: str) -> TrainPipelineConfig:
    with draccus.config_type("json"):
        return draccus.parse(TrainPipelineConfig, str(CONFIGS / name), args=["--dataset.repo_id=local/x", *overrides])


@pytest.mark.parametrize("name", sorted(p.name for p in CONFIGS.glob("*.json")))
def test_config_parses_to_a_pad_policy_without_stale_paths(name):
    cfg = parse(name)
    assert isinstance(cfg.policy, PadConfig) and cfg.policy.push_to_hub is False
    assert cfg.dataset.root is None  # the user's dataset comes from the command line


def test_cpu_config_trains_offline_and_its_variants_are_overrides():
    from conftest import tiny_features, tiny_stats, train_batch

    inputs, outputs = tiny_features(image_shape=(3, 64, 64), state_dim=4, action_dim=4)
    policy_cfg = parse("pad_metaworld_cpu.json").policy
    policy_cfg.input_features, policy_cfg.output_features = inputs, outputs
    policy = PadPolicy(policy_cfg, dataset_stats=tiny_stats(4, 4))  # offline: pixels + the bundled text model
    loss, _ = policy.forward(train_batch(policy_cfg, batch_size=2))
    assert torch.isfinite(loss)
    assert policy.spec.latent_size == 32 and policy.config.executor == "action_queue"
    # It samples with DPM-Solver++ at 10 steps (docs/results.md: as good as DDIM 20 on held-out demos).
    from diffusers import DPMSolverMultistepScheduler

    assert policy.config.num_inference_steps == 10
    assert all(isinstance(s, DPMSolverMultistepScheduler) for s in policy.diffusion.samplers.values())
    # It acts with the average of the weights once trained (docs/results.md: the weights' average).
    assert policy.config.ema_decay == 0.999 and policy.ema is not None
    policy.update()
    assert policy.acting_model is policy.ema.module

    pose = parse("pad_metaworld_cpu.json", "--policy.pose_target=state").policy
    assert pose.executor == "pose_controller" and pose.action_delta_indices is None
    # Its controller may replan as often as the episode needs (docs/results.md: the cap of 20 predictions
    # left the pose run short of the button and the drawer); the paper's config keeps the authors' 20.
    assert pose.controller_max_replans is None
    assert parse("pad_metaworld_cpu.json", "--policy.controller_max_replans=20").policy.controller_max_replans == 20
    small = parse("pad_metaworld_cpu.json", "--policy.model_size=small").policy
    assert (small.depth, small.hidden_size) == (8, 256)
    assert parse("pad_metaworld_cpu.json", "--policy.num_inference_steps=5").policy.num_inference_steps == 5


def test_paper_recipe_builds_the_papers_xl2():
    """The appendix table: XL/2 has 257 tokens and 661M parameters (ours: 2.6% more, the pose MLP and the
    k-frame image head); k=3 futures 4 frames apart; 75 DDIM steps; the ramp 0 -> 2 over 100k steps."""
    from lerobot_pad.model.dit import JointDiTSpec

    policy = parse("pad_xl2_metaworld_paper.json").policy
    spec = JointDiTSpec(
        depth=policy.depth, hidden_size=policy.hidden_size, num_heads=policy.num_heads, mlp_ratio=policy.mlp_ratio,
        n_future=policy.n_future_frames, latent_channels=4, latent_size=policy.image_size // 8,
        patch_size=policy.patch_size, pose_current_dim=4, pose_target_dim=policy.n_future_frames * 4, text_dim=512,
    )
    with torch.device("meta"):  # shapes only: no 2.7 GB of weights
        parameters = sum(p.numel() for p in JointDiT(spec).parameters())
    assert spec.num_tokens == 257 and parameters == pytest.approx(661e6, rel=0.03)
    assert policy.frame_delta_indices == [0, 4, 8, 12] and policy.executor == "pose_controller"
    assert policy.controller_max_replans == 20  # the authors' cap
    assert policy.observation_delta_indices is None  # the latent cache ("auto"): LeRobot decodes only "now"
    assert policy.num_inference_steps == 75 and policy.image_encoder == "sd-vae"
    assert policy.text_encoder == "openai/clip-vit-base-patch32"


def _documented_defaults() -> dict[str, tuple[str, str]]:
    """{field: (default, the paper's)} from the defaults table of docs/own_robot.md."""
    import re

    text = (Path(__file__).parents[1] / "docs" / "own_robot.md").read_text()
    table = text.split("## The defaults of `--policy.type=pad`", 1)[1]
    rows = re.findall(r"^\| `(\w+)` \| `([^`]+)` \| `([^`]+)` \|", table, flags=re.M)
    return {name: (default, paper) for name, default, paper in rows}


def test_the_defaults_of_policy_type_pad_are_the_documented_ones():
    """`lerobot-train --policy.type=pad` alone: the small-data settings docs/own_robot.md lists; the paper's
    column is PAPER_SETTINGS, which the paper's config file and imported checkpoints use."""
    from lerobot_pad.configuration_pad import PAPER_SETTINGS

    documented = _documented_defaults()
    assert len(documented) >= 9
    defaults = PadConfig(device="cpu")
    paper_file = parse("pad_xl2_metaworld_paper.json").policy
    for name, (default, paper) in documented.items():
        assert str(getattr(defaults, name)) == default, name
        if name == "model_size":
            assert paper_file.model_size == paper
            continue
        assert str(PAPER_SETTINGS[name]) == paper, name
        assert getattr(paper_file, name) == PAPER_SETTINGS[name], name
    assert set(PAPER_SETTINGS) <= set(documented)
    assert (defaults.image_encoder, defaults.image_size) == ("pixels", 32)  # offline: no VAE, no Hub


def test_the_robot_config_counts_its_horizons_in_seconds():
    policy = parse("pad_robot.json").policy
    assert policy.seconds_pending and policy.cameras is None  # every camera; frames once the fps is known
    policy.use_fps(30)
    assert (policy.frame_interval, policy.action_horizon, policy.n_action_steps) == (6, 24, 8)
    # fine-tuned on a 10 fps robot: the frames are counted again, the chunk (a network shape) is kept
    policy.use_fps(10)
    assert (policy.frame_interval, policy.action_horizon) == (2, 24)
    slow = parse("pad_robot.json").policy
    slow.use_fps(5)  # 0.8 s is 4 steps at 5 fps: the queue cannot execute 8 of them
    assert (slow.frame_interval, slow.action_horizon, slow.n_action_steps) == (1, 4, 4)
    explicit = PadConfig(device="cpu", frame_interval_s=0.2, action_horizon=16, fps=30)
    assert (explicit.frame_interval, explicit.action_horizon) == (6, 16)  # a given chunk length is kept
    off = parse("pad_robot.json", "--policy.latent_cache=off", "--policy.fps=30").policy
    with pytest.raises(ValueError, match="--policy.fps=10"):
        off.use_fps(10)  # LeRobot loaded the frames for 30 fps
