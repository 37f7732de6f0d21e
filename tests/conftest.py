"""Shared fixtures: tiny PAD configs, random batches, a tiny generated LeRobotDataset."""

from __future__ import annotations

import os
import signal
from types import SimpleNamespace

os.environ.setdefault("HF_HUB_OFFLINE", "1")
# A suite started where SIGINT is ignored (a shell's background job) would hand that to every child it
# starts, and the tests that stop a child with Ctrl-C would wait for it forever.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("WANDB_MODE", "disabled")

import pytest  # noqa: E402
import torch  # noqa: E402
from lerobot.configs.types import FeatureType, PolicyFeature  # noqa: E402

from lerobot_pad import PadConfig, PadPolicy  # noqa: E402

STATE_DIM, ACTION_DIM = 4, 3


@pytest.fixture(autouse=True)
def _scheduling_policy_unchanged():
    """No test may leave the suite's process with another CPU scheduling policy: every later test's
    subprocesses would inherit it (LeRobot's AV1 encoder, run as root, makes it real-time; see
    lerobot_pad.thread_priority)."""
    if not hasattr(os, "sched_getscheduler"):
        yield
        return
    before = os.sched_getscheduler(0), os.sched_getparam(0)
    yield
    after = os.sched_getscheduler(0), os.sched_getparam(0)
    if after != before:
        os.sched_setscheduler(0, *before)
        pytest.fail(f"the test left the process at scheduling policy {after[0]}, priority {after[1].sched_priority} "
                    f"(it had {before[0]}, {before[1].sched_priority}); write datasets through "
                    "lerobot_pad.datasets.writing.save_episode and lerobot_pad.compat.finish_dataset")


TASKS = ["reach the red corner", "reach the blue corner"]


def tiny_features(image_shape=(3, 24, 24), state_dim=STATE_DIM, action_dim=ACTION_DIM, extra_shape=None):
    inputs = {
        "observation.image": PolicyFeature(FeatureType.VISUAL, image_shape),
        "observation.state": PolicyFeature(FeatureType.STATE, (state_dim,)),
    }
    if extra_shape is not None:
        inputs["observation.depth"] = PolicyFeature(FeatureType.VISUAL, extra_shape)
    return inputs, {"action": PolicyFeature(FeatureType.ACTION, (action_dim,))}


def tiny_config(extra: bool = False, **overrides) -> PadConfig:
    """A PAD config small enough that a training step takes milliseconds."""
    inputs, outputs = tiny_features(extra_shape=(1, 24, 24) if extra else None)
    kwargs = dict(
        input_features=inputs,
        output_features=outputs,
        device="cpu",
        model_size="tiny",
        depth=2,
        hidden_size=32,
        num_heads=2,
        patch_size=4,
        image_size=16,
        n_future_frames=2,
        frame_interval=2,
        num_inference_steps=3,
        loss_weight_ramp_steps=10,
        pose_loss_weight_start=1.0,
        pose_loss_weight_end=1.0,
        extra_loss_weight_start=1.0,
        extra_loss_weight_end=1.0,
        # The paper's training and sampling (not the small-data defaults), which these tests were written for.
        prediction_type="epsilon",
        solver="ddim",
        ema_decay=0.0,
        n_action_steps=1,
        controller_max_replans=20,
        optimizer_lr=1e-4,
    )
    if extra:
        kwargs.update(extra_feature="observation.depth", extra_size=16, extra_patch_size=8)
    kwargs.update(overrides)
    return PadConfig(**kwargs)


def config_for_dataset(dataset_features: dict, **overrides) -> PadConfig:
    """A PadConfig whose features are a LeRobotDataset's, split as LeRobot's make_policy splits them."""
    from lerobot_pad.compat import dataset_to_policy_features

    features = dataset_to_policy_features(dataset_features)
    return PadConfig(
        device="cpu",
        input_features={key: ft for key, ft in features.items() if ft.type is not FeatureType.ACTION},
        output_features={key: ft for key, ft in features.items() if ft.type is FeatureType.ACTION},
        **overrides,
    )


def tiny_stats(state_dim=STATE_DIM, action_dim=ACTION_DIM) -> dict:
    def one(dim):
        return {"min": -torch.ones(dim), "max": torch.ones(dim), "mean": torch.zeros(dim), "std": torch.ones(dim)}

    return {"observation.state": one(state_dim), "action": one(action_dim)}


def _flat_stats(dim: int, low: float, high: float) -> dict:
    return {"min": torch.full((dim,), low), "max": torch.full((dim,), high), "mean": torch.zeros(dim), "std": torch.ones(dim)}


def dataset_meta_like(repo_id: str, state_dim: int, action_dim: int, low: float, high: float, frames: int = 100):
    """What PadPolicy reads of a LeRobotDatasetMetadata: features, stats, repo id, frame count."""
    features = {
        "observation.image": {"dtype": "image", "shape": (24, 24, 3), "names": ["height", "width", "channels"]},
        "observation.state": {"dtype": "float32", "shape": (state_dim,), "names": None},
        "action": {"dtype": "float32", "shape": (action_dim,), "names": None},
    }
    stats = {"observation.state": _flat_stats(state_dim, low, high), "action": _flat_stats(action_dim, low, high)}
    return SimpleNamespace(repo_id=repo_id, total_frames=frames, features=features, stats=stats, fps=10)


def train_batch(config: PadConfig, batch_size: int = 4, generator: torch.Generator | None = None) -> dict:
    """A random training batch shaped as LeRobot's dataloader gives it with PAD's delta indices."""
    g = generator or torch.Generator().manual_seed(0)
    t = config.n_future_frames + 1
    c, h, w = config.input_features["observation.image"].shape
    batch = {
        "observation.image": torch.rand(batch_size, t, c, h, w, generator=g),
        "observation.state": torch.rand(batch_size, t, config.state_dim, generator=g) * 2 - 1,
        "action": torch.rand(batch_size, config.action_horizon, config.action_dim, generator=g) * 2 - 1,
        "task": [TASKS[i % len(TASKS)] for i in range(batch_size)],
    }
    if config.extra_feature:
        ce, he, we = config.input_features[config.extra_feature].shape
        batch[config.extra_feature] = torch.rand(batch_size, t, ce, he, we, generator=g)
    return batch


def observation(config: PadConfig, batch_size: int = 2, image_hw=(24, 24), seed: int = 1) -> dict:
    """An env-like observation (no time dimension) as lerobot-eval gives it after preprocessing."""
    g = torch.Generator().manual_seed(seed)
    return {
        "observation.image": torch.rand(batch_size, 3, *image_hw, generator=g),
        "observation.state": torch.rand(batch_size, config.state_dim, generator=g) * 2 - 1,
        "task": [TASKS[i % len(TASKS)] for i in range(batch_size)],
    }


def randomize(policy: PadPolicy, std: float = 0.1, seed: int = 0) -> PadPolicy:
    """DiT's zero init makes every output 0; tests of information flow need non-zero weights."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in policy.model.parameters():
            p.copy_(torch.randn(p.shape, generator=g) * std)
    return policy


@pytest.fixture(scope="session", autouse=True)
def latent_cache_in_tmp(tmp_path_factory):
    """latent_cache="auto" (on for both encoders) writes into a throwaway folder, never ~/.cache; the
    subprocesses a test starts inherit it. Session-scoped, so that it is set before the module-scoped
    fixtures that run lerobot-train (a function-scoped one would come after them)."""
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("LEROBOT_PAD_LATENT_CACHE", str(tmp_path_factory.mktemp("latent_cache_auto")))
        yield


@pytest.fixture
def make_policy():
    def _make(extra: bool = False, stats: bool = True, **overrides) -> PadPolicy:
        config = tiny_config(extra=extra, **overrides)
        return PadPolicy(config, dataset_stats=tiny_stats(config.state_dim, config.action_dim) if stats else None)

    return _make


@pytest.fixture(scope="session")
def toy_dataset_root(tmp_path_factory):
    """A tiny LeRobotDataset written with LeRobot's own API (8 episodes x 16 frames, 32x32 images)."""
    from lerobot_pad.datasets.toy import make_toy_dataset

    root = tmp_path_factory.mktemp("data") / "pad_toy"
    make_toy_dataset(root, episodes=4, length=16, image_size=32)
    return root
