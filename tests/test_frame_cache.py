"""Decoding each stored frame once: with the latent cache on (the default, for both encoders) LeRobot loads
only the current row of each observation key and of the action, and PadPolicy takes the k+1 latents of the
camera and of the extra modality, and the k future states or the action chunk, from the cache. Training
sees the same tensors and the same loss as when LeRobot decodes the k+1 frames (latent_cache=off); the
cache never serves another frame's latent; the offline tools still load the true k+1 frames and chunks."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import config_for_dataset, randomize

from lerobot_pad import PadPolicy, make_pad_pre_post_processors
from lerobot_pad.datasets.toy import TOY_REPO_ID, make_toy_dataset, render, toy_episode, toy_features
from lerobot_pad.features import DEPTH
from lerobot_pad.latents.store import LatentCacheError
from lerobot_pad.loading import frame_delta_timestamps, open_dataset

ROOT = Path(__file__).resolve().parents[1]
DEPTH_REPO_ID = "local/pad_toy_depth"


def make_depth_dataset(root: Path, episodes: int = 3, length: int = 10, size: int = 32, seed: int = 0) -> Path:
    """The toy dataset plus a depth camera (3 equal channels, as our Meta-World collector stores it)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    features = toy_features(size) | {DEPTH: {"dtype": "image", "shape": (size, size, 3),
                                             "names": ["height", "width", "channels"]}}
    dataset = LeRobotDataset.create(DEPTH_REPO_ID, 10, features, root=root, use_videos=False)
    rng = np.random.default_rng(seed)
    ys, xs = np.mgrid[0:size, 0:size]
    for episode in range(episodes):
        goal = ("red", "green", "blue", "yellow")[episode % 4]
        states, actions = toy_episode(rng, goal, length)
        for state, action in zip(states, actions, strict=True):
            cx, cy = (state + 1) / 2 * (size - 1)
            depth = np.clip(255 - 6 * np.hypot(xs - cx, ys - cy), 0, 255).astype(np.uint8)
            dataset.add_frame({"observation.image": render(state, size), DEPTH: np.repeat(depth[..., None], 3, -1),
                               "observation.state": state, "action": action, "task": f"reach the {goal} corner"})
        dataset.save_episode()
    dataset.finalize()
    return root


@pytest.fixture(scope="module")
def depth_root(tmp_path_factory) -> Path:
    """3 episodes x 10 frames: k=2 frames 4 apart reach past every episode's end (clamped)."""
    return make_depth_dataset(tmp_path_factory.mktemp("data") / "toy_depth")


def _meta(root: Path, repo_id: str = DEPTH_REPO_ID):
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    return LeRobotDatasetMetadata(repo_id, root=root)


def _config(meta, cache, extra: bool = True, **overrides):
    kwargs = dict(image_encoder="pixels", image_size=16, depth=2, hidden_size=64, num_heads=2, patch_size=2,
                  n_future_frames=2, frame_interval=4, latent_cache=str(cache), loss_weight_ramp_steps=0)
    if extra:
        kwargs |= dict(extra_feature=DEPTH, extra_size=16, extra_patch_size=8)
    return config_for_dataset(meta.features, **(kwargs | overrides))


def _policy(config, meta) -> PadPolicy:
    """As LeRobot's make_policy builds it for lerobot-train: with the dataset's stats and metadata."""
    torch.manual_seed(0)
    return PadPolicy(config, dataset_stats=meta.stats, dataset_meta=meta)


def _batch(root: Path, config, meta, repo_id: str = DEPTH_REPO_ID, **dataset_kwargs) -> dict:
    """Every sample as one preprocessed batch, shuffled, loaded as lerobot-train loads it for `config`."""
    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    dataset = LeRobotDataset(repo_id, root=root, delta_timestamps=resolve_delta_timestamps(config, meta),
                             **dataset_kwargs)
    loader = torch.utils.data.DataLoader(dataset, batch_size=len(dataset), shuffle=True,
                                         generator=torch.Generator().manual_seed(0))
    preprocessor, _ = make_pad_pre_post_processors(config, dataset_stats=meta.stats)
    return preprocessor(next(iter(loader)))


@pytest.mark.parametrize("pose_target", ["action", "state"])
def test_the_cache_gives_the_tensors_and_loss_of_decoding_every_frame(depth_root, tmp_path, pose_target):
    meta = _meta(depth_root)
    off_config = _config(meta, "off", pose_target=pose_target)
    on_config = _config(meta, tmp_path / "cache", pose_target=pose_target)
    off_batch, on_batch = _batch(depth_root, off_config, meta), _batch(depth_root, on_config, meta)
    k = off_config.n_future_frames
    assert off_batch["observation.image"].shape == (30, k + 1, 3, 32, 32)
    assert on_batch["observation.image"].shape == (30, 3, 32, 32)  # LeRobot decoded only the current frame
    assert on_batch[DEPTH].shape == (30, 3, 32, 32) and on_batch["observation.state"].shape == (30, 2)
    assert torch.equal(on_batch["index"], off_batch["index"])  # the same samples, in the same order

    off, on = _policy(off_config, meta), _policy(on_config, meta)
    assert off.inputs.latent_cache is None and on.inputs.latent_cache is not None
    randomize(off)  # DiT's zero init would give the same loss whatever the inputs
    on.load_state_dict(off.state_dict())
    want, got = off.inputs.sample_latents(off_batch), on.inputs.sample_latents(on_batch)  # the second builds the stores
    assert got.image.shape == (30, k + 1, 3, 16, 16) and got.extra.shape == (30, k + 1, 1, 16, 16)
    tolerance = dict(rtol=0, atol=1e-3)  # float16 storage of values in [-1, 1]
    torch.testing.assert_close(got.image, want.image, **tolerance)  # per sample, per frame, incl. clamped ones
    torch.testing.assert_close(got.extra, want.extra, **tolerance)
    # pose targets read from the dataset's state / action column, normalised as LeRobot's preprocessor does
    if pose_target == "state":
        torch.testing.assert_close(got.future_states, want.future_states, rtol=0, atol=1e-6)
        assert got.actions is None and want.future_states.shape == (30, k, 2)
    else:
        assert on_batch["action"].shape == (30, 2)  # LeRobot loaded only the current action
        assert off_batch["action"].shape == (30, off_config.action_horizon, 2)
        torch.testing.assert_close(got.actions, off_batch["action"], rtol=0, atol=1e-6)  # clamped chunks too
        assert got.future_states is None and want.future_states is None and want.actions is None
    torch.testing.assert_close(on.inputs.current_pose(on_batch), off.inputs.current_pose(off_batch))

    torch.manual_seed(3)
    loss_off, info_off = off.forward(off_batch)
    torch.manual_seed(3)
    loss_on, info_on = on.forward(on_batch)
    names = ("image_loss", "pose_loss", "extra_loss")
    for name in names:
        assert info_on[name] == pytest.approx(info_off[name], rel=1e-4), name
    assert loss_on.item() == pytest.approx(loss_off.item(), rel=1e-4)
    # the comparison can fail: the same batch without motion (every future frame and state = now) differs
    still = dict(off_batch)
    for key in (off_config.camera_key, DEPTH, "observation.state", "action"):
        still[key] = off_batch[key][:, :1].expand_as(off_batch[key])
    torch.manual_seed(3)
    info_still = off.forward(still)[1]
    for name in names:
        assert info_still[name] != pytest.approx(info_off[name], rel=1e-4), name


def test_the_cache_never_serves_another_frame(depth_root, tmp_path):
    meta = _meta(depth_root)
    config = _config(meta, tmp_path / "cache")
    batch = _batch(depth_root, config, meta)
    policy = _policy(config, meta)
    policy.inputs.sample_latents(batch)
    stores = policy.inputs.latent_cache.store, policy.inputs.latent_cache.extra_store
    assert stores[0].folder != stores[1].folder  # one store per camera (and encoder)
    assert stores[0].key["camera"] == "observation.image" and stores[1].key["camera"] == DEPTH

    def fails(match: str, **changed) -> None:
        with pytest.raises(LatentCacheError, match=match):
            policy.inputs.sample_latents(dict(batch, **changed))

    fails("not the ones the latent cache", index=batch["index"] + 1)  # an off-by-one index
    fails("not the ones the latent cache", episode_index=(batch["episode_index"] + 1) % 3)  # other episode bounds
    swapped = batch["observation.image"].clone()
    swapped[4] = swapped[7]  # one sample's frame replaced by another frame
    fails("1 of 30 frames", **{"observation.image": swapped})
    fails("not the ones the latent cache", **{DEPTH: batch["observation.image"]})  # another camera's frame
    fails(r"image_transforms.*--policy\.latent_cache=off", **{"observation.image": batch["observation.image"] * 0.9})

    # another encoder (size): another store, never the first one's latents
    smaller = _policy(_config(meta, tmp_path / "cache", image_size=8), meta)
    assert smaller.inputs.sample_latents(batch).image.shape[-1] == 8
    assert smaller.inputs.latent_cache.store.folder not in {s.folder for s in stores}


def test_only_the_current_frame_and_no_cache_fails_with_the_fix(depth_root, tmp_path):
    meta = _meta(depth_root)
    config = _config(meta, tmp_path / "cache")
    batch = _batch(depth_root, config, meta)
    no_meta = PadPolicy(config, dataset_stats=meta.stats)  # a user's own loop, without dataset_meta
    with pytest.raises(ValueError, match=r"only the current frame.*dataset_meta.*--policy\.latent_cache=off"):
        no_meta.forward(batch)
    with pytest.raises(ValueError, match="no 'index'"):
        _policy(config, meta).forward({k: v for k, v in batch.items() if k != "index"})


def test_image_transforms_stop_the_run_with_the_fix(tmp_path):
    from lerobot_pad.compat import ImageTransforms, ImageTransformsConfig

    root = tmp_path / "toy"
    make_toy_dataset(root, episodes=2, length=10, image_size=32)
    meta = _meta(root, TOY_REPO_ID)
    config = _config(meta, tmp_path / "cache", extra=False)
    transforms = ImageTransforms(ImageTransformsConfig(enable=True, max_num_transforms=3))
    torch.manual_seed(0)
    batch = _batch(root, config, meta, TOY_REPO_ID, image_transforms=transforms)
    with pytest.raises(LatentCacheError, match=r"image_transforms.enable=true.*set --policy\.latent_cache=off"):
        _policy(config, meta).forward(batch)


def test_rebuilt_when_the_dataset_changes(tmp_path):
    root = tmp_path / "toy"
    make_depth_dataset(root, episodes=2, seed=0)
    meta = _meta(root)
    config = _config(meta, tmp_path / "cache")
    first = _policy(config, meta)
    first.inputs.sample_latents(_batch(root, config, meta))

    shutil.rmtree(root)
    make_depth_dataset(root, episodes=2, seed=1)  # same size and layout, other frames
    meta = _meta(root)
    config = _config(meta, tmp_path / "cache")
    policy = _policy(config, meta)
    served = policy.inputs.sample_latents(_batch(root, config, meta))
    assert policy.inputs.latent_cache.store.folder != first.inputs.latent_cache.store.folder
    off = _policy(_config(meta, "off"), meta)
    expected = off.inputs.sample_latents(_batch(root, off.config, meta))
    torch.testing.assert_close(served.image, expected.image, rtol=0, atol=1e-3)
    torch.testing.assert_close(served.extra, expected.extra, rtol=0, atol=1e-3)


def test_the_offline_tools_still_load_the_true_future_frames(depth_root, tmp_path):
    """open_dataset (lerobot-pad-evaluate-dataset, lerobot-pad-imagine) loads the k+1 frames of a policy
    whose cache is on, the same LeRobot loads with the cache off; predict's conditioning modes run on them."""
    from lerobot.datasets.factory import resolve_delta_timestamps

    meta = _meta(depth_root)
    on_config = _config(meta, tmp_path / "cache", pose_target="state", noise_levels="independent")
    assert on_config.observation_delta_indices is None and on_config.frame_delta_indices == [0, 4, 8]
    off_deltas = resolve_delta_timestamps(_config(meta, "off", pose_target="state"), meta)  # lerobot-train, off
    assert frame_delta_timestamps(on_config, meta) == off_deltas
    action_on = _config(meta, tmp_path / "cache")  # action targets: the chunk too
    assert action_on.action_delta_indices is None and len(action_on.action_chunk_indices) == action_on.action_horizon
    assert frame_delta_timestamps(action_on, meta) == resolve_delta_timestamps(_config(meta, "off"), meta)
    dataset = open_dataset(on_config, depth_root, DEPTH_REPO_ID)
    item = dataset[25]  # 4 frames before the end of the last episode: its last future is clamped
    assert item["observation.image"].shape == (3, 3, 32, 32) and item[DEPTH].shape == (3, 3, 32, 32)
    assert item["observation.state"].shape == (3, 2) and item["observation.image_is_pad"].tolist() == [False, False, True]

    policy = PadPolicy(on_config, dataset_stats=meta.stats).eval()  # loaded for evaluation: no cache
    loader = torch.utils.data.DataLoader(dataset, batch_size=4)
    preprocessor, _ = make_pad_pre_post_processors(on_config, dataset_stats=meta.stats)
    batch = preprocessor(next(iter(loader)))
    for mode in ("inverse_dynamics", "forward_dynamics"):
        prediction = policy.predict(batch, num_inference_steps=2, mode=mode)
        assert prediction.poses.shape == (4, 2, 2) and prediction.extra_latents.shape == (4, 2, 1, 16, 16)


# --- a real lerobot-train run -----------------------------------------------------------------------
# lerobot-train's own main, with LeRobotDataset.__getitem__ wrapped to record what LeRobot decoded.
RECORDING_TRAIN = textwrap.dedent(
    """
    import atexit, sys
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.scripts.lerobot_train import main

    getitem, seen = LeRobotDataset.__getitem__, {"shapes": set(), "deltas": set()}
    getitems = getattr(LeRobotDataset, "__getitems__", None)  # LeRobot 0.5+: the DataLoader's batch fetch

    def record(self, item):
        seen["shapes"].add(tuple(item["observation.image"].shape))
        seen["deltas"].add(tuple(sorted(self.delta_timestamps or {})))
        return item

    LeRobotDataset.__getitem__ = lambda self, idx: record(self, getitem(self, idx))
    if getitems is not None:
        LeRobotDataset.__getitems__ = lambda self, indices: [record(self, i) for i in getitems(self, indices)]
    atexit.register(lambda: print("DECODED", sorted(seen["shapes"]), sorted(seen["deltas"]), flush=True))
    sys.argv = ["lerobot-train", *sys.argv[1:]]
    main()
    """
)


def test_lerobot_train_with_pixels_decodes_only_the_current_frame(tmp_path):
    root = tmp_path / "toy"
    make_toy_dataset(root, episodes=3, length=10, image_size=32)
    cache = tmp_path / "auto"
    cmd = [sys.executable, "-c", RECORDING_TRAIN, "--policy.type=pad", "--policy.model_size=tiny",
           "--policy.image_size=16", "--policy.depth=2", "--policy.hidden_size=64", "--policy.num_heads=2",
           "--policy.n_future_frames=2", "--policy.pose_target=state", "--policy.device=cpu",
           "--policy.push_to_hub=false", f"--dataset.repo_id={TOY_REPO_ID}", f"--dataset.root={root}",
           "--num_workers=0", "--batch_size=4", "--log_freq=1", "--steps=3",
           "--save_freq=3", f"--output_dir={tmp_path / 'run'}"]
    env = dict(os.environ, HF_HUB_OFFLINE="1", WANDB_MODE="disabled", TOKENIZERS_PARALLELISM="false",
               LEROBOT_PAD_LATENT_CACHE=str(cache), PYTHONPATH=f"{ROOT}{os.pathsep}{os.environ.get('PYTHONPATH', '')}")
    env.pop("PYTEST_CURRENT_TEST", None)
    result = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600, check=False)
    log = result.stdout + result.stderr
    assert result.returncode == 0, log[-6000:]
    assert "PAD latent cache: encoding 30 frames of observation.image" in log  # the default "auto", pixels
    assert "step:3" in log.replace(" ", "") or "step: 3" in log
    (decoded,) = [line for line in log.splitlines() if line.startswith("DECODED")]
    assert decoded == "DECODED [(3, 32, 32)] [()]", decoded  # one frame per sample, no observation deltas
    assert len([p for p in cache.iterdir() if p.is_dir()]) == 1


def test_cache_latents_command_builds_the_extra_store_too(depth_root, tmp_path):
    from lerobot_pad.cli.cache_latents import cache_latents, parse

    cache = tmp_path / "cache"
    cfg = parse([f"--dataset.repo_id={DEPTH_REPO_ID}", f"--dataset.root={depth_root}", "--policy.type=pad",
                 f"--policy.extra_feature={DEPTH}", "--policy.extra_size=16", "--policy.extra_patch_size=8",
                 "--policy.image_size=16", "--policy.n_future_frames=2", f"--policy.latent_cache={cache}",
                 "--policy.device=cpu", "--policy.push_to_hub=false"])
    folders = cache_latents(cfg)
    assert len(folders) == 2 and all(folder.parent == cache for folder in folders)
    meta = _meta(depth_root)
    policy = _policy(_config(meta, cache), meta)  # training finds the command's stores (same keys)
    policy.inputs.sample_latents(_batch(depth_root, policy.config, meta))
    assert [policy.inputs.latent_cache.store.folder, policy.inputs.latent_cache.extra_store.folder] == folders
