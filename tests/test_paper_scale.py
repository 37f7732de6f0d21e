"""The paper-scale recipe (configs/pad_xl2_metaworld_paper.json: XL/2, SD-VAE, CLIP) at tiny size on the CPU:
the config with its model shrunk by flags and tiny SD-VAE / CLIP folders in their real formats trains and plans,
in float32 and under bfloat16 autocast (the precision LeRobot's loops give it on a GPU), and LeRobot's own
lerobot-train / lerobot-eval run it with mixed precision on. docs/paper_scale.md gives the full-size commands."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import randomize
from lerobot.configs.types import FeatureType, PolicyFeature
from test_encoders import tiny_clip_dir, tiny_vae_dir  # noqa: F401  (module fixtures: SD-VAE and CLIP folders)

from lerobot_pad import PadPolicy

ROOT = Path(__file__).parents[1]
PAPER = ROOT / "configs" / "pad_xl2_metaworld_paper.json"
SPY = Path(__file__).with_name("autocast_spy.py")
sys.path.insert(0, str(ROOT / "benchmarks"))
import bench_paper_scale  # noqa: E402

# Meta-World's hand xyz (m) and gripper opening, and its 4-d action in [-1, 1].
STATE_LOW, STATE_HIGH = [-0.5, 0.3, 0.0, 0.0], [0.5, 0.9, 0.3, 1.0]


def shrink(vae: Path, clip: Path) -> list[str]:
    """The flags that make the paper's XL/2 tiny (depth, width, heads; patch 2 and k=3 kept) and point its
    encoders at the tiny folders; 3 DDIM steps instead of 75."""
    return ["--policy.depth=2", "--policy.hidden_size=64", "--policy.num_heads=2", f"--policy.vae={vae}",
            f"--policy.text_encoder={clip}", "--policy.image_size=32", "--policy.num_inference_steps=3",
            "--policy.device=cpu"]


def metaworld_stats() -> dict:
    state = {"min": torch.tensor(STATE_LOW), "max": torch.tensor(STATE_HIGH), "mean": torch.tensor([0.0, 0.6, 0.15, 0.5]),
             "std": torch.tensor([0.2, 0.2, 0.1, 0.3])}
    return {"observation.state": state,
            "action": {"min": -torch.ones(4), "max": torch.ones(4), "mean": torch.zeros(4), "std": torch.ones(4)}}


def paper_policy(vae: Path, clip: Path, *flags: str) -> PadPolicy:
    config = bench_paper_scale.paper_policy_config(*shrink(vae, clip), "--policy.latent_cache=off", *flags)
    config.input_features = {"observation.image": PolicyFeature(FeatureType.VISUAL, (3, 48, 48)),
                             "observation.state": PolicyFeature(FeatureType.STATE, (4,))}
    config.output_features = {"action": PolicyFeature(FeatureType.ACTION, (4,))}
    return PadPolicy(config, dataset_stats=metaworld_stats())


def batches(policy: PadPolicy, batch_size: int = 2) -> tuple[dict, dict]:
    """(a training batch with the k+1 frames and future states, an env observation), Meta-World-shaped."""
    g = torch.Generator().manual_seed(0)
    frames = policy.config.n_future_frames + 1
    low, high = torch.tensor(STATE_LOW), torch.tensor(STATE_HIGH)
    tasks = ["reach the goal", "press the button"][:batch_size]
    train = {"observation.image": torch.rand(batch_size, frames, 3, 48, 48, generator=g),
             "observation.state": torch.rand(batch_size, frames, 4, generator=g) * 2 - 1, "task": tasks}
    state = low + (high - low) * torch.rand(batch_size, 4, generator=g)
    observation = {"observation.image": torch.rand(batch_size, 3, 48, 48, generator=g),
                   "observation.state": policy.normalize_state(state), "task": tasks}
    return train, observation


def test_the_shrunk_paper_config_is_the_papers_structure(tiny_vae_dir, tiny_clip_dir):  # noqa: F811
    """Only the sizes change: k=3 four frames apart, patch 2, the SD-VAE's 4 latent channels, CLIP's projected
    text, future states followed by the pose controller, DDIM on epsilon, the 0 -> 2 ramp; and the spec the
    FLOP benchmark counts is PadPolicy's own."""
    policy = paper_policy(tiny_vae_dir, tiny_clip_dir)
    c, s = policy.config, policy.spec
    assert (c.model_size, s.depth, s.hidden_size, s.patch_size) == ("XL/2", 2, 64, 2)
    assert (s.n_future, c.frame_interval, s.latent_channels) == (3, 4, 4)
    assert policy.encoders.text.is_clip and type(policy.encoders.image).__name__ == "VaeEncoder"
    assert (c.pose_target, c.executor, c.solver, c.prediction_type) == ("state", "pose_controller", "ddim", "epsilon")
    assert (c.pose_loss_weight_start, c.pose_loss_weight_end, c.loss_weight_ramp_steps) == (0.0, 2.0, 100_000)
    benchmark = bench_paper_scale.paper_spec(c, latent_channels=s.latent_channels, latent_size=s.latent_size,
                                             text_dim=policy.encoders.text.dim)
    assert benchmark == s
    # the analytic count of the benchmark is FlopCounterMode's, at this size too
    forward, train, _ = bench_paper_scale.counted_flops(s)
    assert bench_paper_scale.analytic_forward_flops(s).total == pytest.approx(forward, rel=1e-3)
    assert train == pytest.approx(3 * forward, rel=0.03)  # less: no gradient for the input frames


def test_bf16_autocast_trains_and_plans(tiny_vae_dir, tiny_clip_dir):  # noqa: F811
    """Under torch.autocast("cpu", bfloat16), as lerobot-train's accelerator.autocast() and lerobot-eval's
    --policy.use_amp run the policy: the loss is the float32 one within bf16 rounding, the gradients and the
    optimiser state stay float32, the weights' average updates, and a plan (DDIM in float32 around the bf16
    denoiser) comes back float32, close to the float32 plan, as actions numpy can take."""
    policy = randomize(paper_policy(tiny_vae_dir, tiny_clip_dir, "--policy.ema_decay=0.9"), std=0.05)
    train, observation = batches(policy)

    def loss(autocast: bool) -> torch.Tensor:
        torch.manual_seed(1)
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=autocast):
            value, _ = policy.forward(train)
        return value

    policy.train()
    full, mixed = loss(False), loss(True)
    assert mixed.dtype == torch.float32 and torch.isfinite(mixed)
    assert mixed.item() == pytest.approx(full.item(), rel=0.05)
    optimizer = torch.optim.AdamW(policy.get_optim_params(), lr=1e-4)
    mixed.backward()
    grads = [p.grad for p in policy.model.parameters() if p.grad is not None]
    assert grads and all(g.dtype == torch.float32 and torch.isfinite(g).all() for g in grads)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        optimizer.step()
        policy.update()
    assert policy.ema.started and all(p.dtype == torch.float32 for p in policy.ema.parameters())
    assert all(v.dtype == torch.float32 for state in optimizer.state.values() for v in state.values() if v.ndim)

    # The frozen encoders give the same latents and embeddings under autocast (the latent cache's, float32).
    images = observation["observation.image"]
    with torch.autocast("cpu", dtype=torch.bfloat16):
        latents = policy.encoders.image.encode(images)
        frames = policy.encoders.image.decode(latents)
        policy.encoders.text._cache.clear()
        text = policy.encoders.text(["open the drawer"])
    assert latents.dtype == frames.dtype == text.dtype == torch.float32
    torch.testing.assert_close(latents, policy.encoders.image.encode(images))
    policy.encoders.text._cache.clear()
    torch.testing.assert_close(text, policy.encoders.text(["open the drawer"]))

    policy.eval()

    def plan(autocast: torch.dtype | None):
        torch.manual_seed(2)
        with torch.no_grad(), torch.autocast("cpu", dtype=autocast or torch.bfloat16, enabled=autocast is not None):
            return policy.predict(observation)

    full_plan, bf16_plan = plan(None), plan(torch.bfloat16)
    assert bf16_plan.poses.dtype == bf16_plan.image_latents.dtype == torch.float32
    torch.testing.assert_close(bf16_plan.poses, full_plan.poses, atol=0.05, rtol=0)
    assert (bf16_plan.image_latents - full_plan.image_latents).abs().mean() < 0.05 * full_plan.image_latents.abs().mean()
    # lerobot-eval on a GPU: torch.autocast("cuda") defaults to float16; the CPU's float16 autocast stands in.
    fp16_plan = plan(torch.float16)
    assert fp16_plan.poses.dtype == torch.float32 and torch.isfinite(fp16_plan.poses).all()
    torch.testing.assert_close(fp16_plan.poses, full_plan.poses, atol=0.05, rtol=0)
    with torch.no_grad(), torch.autocast("cpu"):  # lerobot-eval's exact call: bf16, the CPU's default
        policy.reset()
        action = policy.select_action(observation)
        frames = policy.decode_frames(policy.last_prediction)
    assert action.shape == (2, 4) and action.dtype == torch.float32
    assert np.isfinite(action.numpy()).all()  # lerobot-eval's action.to("cpu").numpy()
    assert frames.dtype == torch.float32 and frames.shape == (2, 3, 3, 32, 32)


# --- LeRobot's own commands ---------------------------------------------------------------------------


def _has_accelerator_config() -> bool:
    """LeRobot >= 0.5 sets mixed precision with --accelerator.mixed_precision; 0.4.4 takes accelerate's."""
    from lerobot.configs.train import TrainPipelineConfig

    return "accelerator" in {f.name for f in dataclasses.fields(TrainPipelineConfig)}


def _env(**extra: str) -> dict[str, str]:
    env = dict(os.environ, HF_HUB_OFFLINE="1", WANDB_MODE="disabled", TOKENIZERS_PARALLELISM="false",
               MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"), OMP_NUM_THREADS="1", **extra)
    env.pop("PYTEST_CURRENT_TEST", None)
    return env


def _run(cmd: list[str], cwd: Path, **env: str) -> str:
    result = subprocess.run(cmd, cwd=cwd, env=_env(**env), capture_output=True, text=True, timeout=900, check=False)
    assert result.returncode == 0, f"{' '.join(cmd)}\n--- stdout\n{result.stdout[-3000:]}\n--- stderr\n{result.stderr[-6000:]}"
    return result.stdout + result.stderr


@pytest.fixture(scope="module")
def metaworld_like_dataset(tmp_path_factory) -> Path:
    """A LeRobotDataset shaped like lerobot/metaworld_mt50 (state 4, action 4, task strings; 32 px frames,
    which PAD resizes anyway): 2 episodes of 20 frames."""
    from lerobot_pad.datasets.writing import write_generated

    features = {
        "observation.image": {"dtype": "image", "shape": (32, 32, 3), "names": ["height", "width", "channels"]},
        "observation.state": {"dtype": "float32", "shape": (4,), "names": None},
        "action": {"dtype": "float32", "shape": (4,), "names": None},
    }
    rng = np.random.default_rng(0)
    low, high = np.array(STATE_LOW, np.float32), np.array(STATE_HIGH, np.float32)

    def frames(episode: int):
        state = low + (high - low) * rng.random(4, dtype=np.float32)
        for t in range(20):
            yield {"observation.image": rng.integers(0, 255, (32, 32, 3), dtype=np.uint8),
                   "observation.state": np.clip(state + 0.01 * t, low, high).astype(np.float32),
                   "action": rng.uniform(-1, 1, 4).astype(np.float32),
                   "task": ["Reach a goal position.", "Press a button."][episode % 2]}

    root = tmp_path_factory.mktemp("mw") / "metaworld_like"
    write_generated(root, "local/metaworld_like", 80, features, 2, frames)
    return root


@pytest.fixture(scope="module")
def bf16_run(metaworld_like_dataset, tiny_vae_dir, tiny_clip_dir, tmp_path_factory):  # noqa: F811
    """lerobot-train --config_path=configs/pad_xl2_metaworld_paper.json, shrunk, 2 steps with bf16 mixed
    precision: accelerate's in LeRobot 0.4.4 (as `accelerate launch --mixed_precision=bf16` on the GPUs),
    --accelerator.mixed_precision=bf16 in LeRobot 0.5+."""
    out = tmp_path_factory.mktemp("paper") / "run"
    flags = [f"--config_path={PAPER}", *shrink(tiny_vae_dir, tiny_clip_dir), "--dataset.repo_id=local/metaworld_like",
             f"--dataset.root={metaworld_like_dataset}", "--steps=2", "--save_freq=2", "--log_freq=1",
             "--num_workers=0", "--batch_size=2", f"--output_dir={out}"]
    if _has_accelerator_config():
        cmd = [sys.executable, str(SPY), "train", *flags, "--accelerator.mixed_precision=bf16"]
    else:
        accelerate = Path(sys.executable).with_name("accelerate")
        cmd = [str(accelerate), "launch", "--num_processes=1", "--num_machines=1", "--mixed_precision=bf16",
               "--dynamo_backend=no", str(SPY), "train", *flags]
    log = _run(cmd, cwd=tmp_path_factory.mktemp("cwd"))
    return out / "checkpoints" / "last" / "pretrained_model", log


def test_lerobot_train_runs_the_paper_config_in_bf16(bf16_run):
    pretrained, log = bf16_run
    assert "PAD denoiser: autocast=True dtype=torch.bfloat16" in log  # LeRobot's loop ran the DiT in bf16
    assert "autocast=False" not in log
    policy = PadPolicy.from_pretrained(pretrained)
    assert int(policy.optimizer_steps) == 2
    assert (policy.config.model_size, policy.spec.depth, policy.config.num_inference_steps) == ("XL/2", 2, 3)
    assert policy.config.image_encoder == "sd-vae" and policy.encoders.text.is_clip
    assert all(torch.isfinite(p).all() for p in policy.model.parameters())


def test_lerobot_eval_plans_with_use_amp(bf16_run, tmp_path):
    """lerobot-eval --policy.use_amp=true on LeRobot's Meta-World env (an episode cut to 12 steps): the pose
    controller follows plans the DiT made under autocast (bf16 on the CPU; float16 on a GPU)."""
    pretrained, _ = bf16_run
    out = tmp_path / "eval"
    log = _run([sys.executable, str(SPY), "eval", f"--policy.path={pretrained}", "--policy.device=cpu",
                "--policy.use_amp=true", "--env.type=metaworld", "--env.task=reach-v3", "--eval.n_episodes=1",
                "--eval.batch_size=1", f"--output_dir={out}"], cwd=tmp_path, MAX_STEPS="12")
    assert "PAD denoiser: autocast=True dtype=torch.bfloat16" in log
    info = json.loads((out / "eval_info.json").read_text())
    assert info["overall"]["n_episodes"] == 1


def test_fine_tuning_from_a_checkpoint_takes_the_papers_run_settings(bf16_run, metaworld_like_dataset, tmp_path):
    """docs/paper_scale.md's adaptation command: --config_path for the run (steps, batch, cadence) and
    --policy.path for the weights and the policy settings (an imported checkpoint's, here the bf16 run's)."""
    pretrained, _ = bf16_run
    out = tmp_path / "adapt"
    _run([str(Path(sys.executable).with_name("lerobot-train")), f"--config_path={PAPER}", f"--policy.path={pretrained}",
          "--policy.device=cpu", "--dataset.repo_id=local/metaworld_like", f"--dataset.root={metaworld_like_dataset}",
          "--steps=1", "--save_freq=1", "--num_workers=0", "--batch_size=2", f"--output_dir={out}"], cwd=tmp_path)
    policy = PadPolicy.from_pretrained(out / "checkpoints" / "last" / "pretrained_model")
    assert policy.spec.depth == 2 and policy.config.loss_weight_ramp_steps == 100_000
    train_config = json.loads((out / "checkpoints" / "last" / "pretrained_model" / "train_config.json").read_text())
    assert train_config["dataset"]["use_imagenet_stats"] is False  # the paper config's (LeRobot's default: True)


def test_the_mt50_groups_of_the_docs_are_lerobots():
    """docs/paper_scale.md evaluates --env.task=easy,medium,hard,very_hard: LeRobot's difficulty groups,
    the 50 tasks once each."""
    try:
        from lerobot.sim.integrations.metaworld import DIFFICULTY_TO_TASKS
    except ImportError:
        from lerobot.envs.metaworld import DIFFICULTY_TO_TASKS
    groups = ["easy", "medium", "hard", "very_hard"]
    assert sorted(DIFFICULTY_TO_TASKS) == sorted(groups)
    tasks = [t for g in groups for t in DIFFICULTY_TO_TASKS[g]]
    assert len(tasks) == len(set(tasks)) == 50
    docs = (ROOT / "docs" / "paper_scale.md").read_text()
    assert "--env.task=easy,medium,hard,very_hard" in docs

