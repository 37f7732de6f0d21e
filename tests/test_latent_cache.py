"""The latent cache of the frozen image encoder (lerobot_pad.latents.training): it serves exactly the latents
of the frames a training batch holds, is keyed and checked so that it never serves another frame's,
survives concurrent and cut-off builds, and lerobot-train builds and uses it on its own."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import config_for_dataset, observation

from lerobot_pad import PadPolicy
from lerobot_pad.datasets.toy import TOY_REPO_ID, make_toy_dataset
from lerobot_pad.latents.store import COMPLETE, LatentCacheError, open_store, store_folder
from lerobot_pad.latents.training import cache_key, cache_root, open_latent_cache

BIN = Path(sys.executable).parent
ROOT = Path(__file__).resolve().parents[1]


def save_tiny_vae(path: Path, seed: int = 0) -> Path:
    from diffusers import AutoencoderKL

    torch.manual_seed(seed)
    vae = AutoencoderKL(
        in_channels=3, out_channels=3, down_block_types=("DownEncoderBlock2D",) * 2,
        up_block_types=("UpDecoderBlock2D",) * 2, block_out_channels=(8, 16), layers_per_block=1,
        latent_channels=4, norm_num_groups=4, sample_size=32, scaling_factor=0.18215,
    )
    vae.save_pretrained(path)
    return path


@pytest.fixture(scope="module")
def vae_dir(tmp_path_factory):
    return save_tiny_vae(tmp_path_factory.mktemp("vae") / "tiny-sd-vae")


@pytest.fixture(scope="module")
def dataset_root(tmp_path_factory):
    """3 episodes x 10 frames, 32 px: k=2 frames 4 apart reach past every episode's end (clamped)."""
    root = tmp_path_factory.mktemp("data") / "toy"
    make_toy_dataset(root, episodes=3, length=10, image_size=32)
    return root


def _meta(root: Path):
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    return LeRobotDatasetMetadata(TOY_REPO_ID, root=root)


def _config(meta, vae: Path, cache: Path | str | None, **overrides):
    kwargs = dict(image_encoder="sd-vae", vae=str(vae), image_size=32, depth=2, hidden_size=64, num_heads=2,
                  patch_size=2, n_future_frames=2, frame_interval=4, latent_cache=None if cache is None else str(cache),
                  loss_weight_ramp_steps=0)
    return config_for_dataset(meta.features, **(kwargs | overrides))


def _policy(meta, vae, cache, **overrides) -> PadPolicy:
    return PadPolicy(_config(meta, vae, cache, **overrides), dataset_stats=meta.stats, dataset_meta=meta)


def _all_samples(root: Path, config, preprocess=None) -> dict:
    """Every sample of the dataset as one batch with its k+1 decoded frames (what LeRobot's dataloader gives
    with latent_cache=off), in a shuffled order."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_pad.loading import frame_delta_timestamps

    meta = _meta(root)
    dataset = LeRobotDataset(TOY_REPO_ID, root=root, delta_timestamps=frame_delta_timestamps(config, meta))
    loader = torch.utils.data.DataLoader(dataset, batch_size=len(dataset), shuffle=True,
                                         generator=torch.Generator().manual_seed(0))
    return next(iter(loader))


def _encoded(policy: PadPolicy, frames: torch.Tensor) -> torch.Tensor:
    """(B, T, 3, H, W) -> (B, T, C, h, w) encoded now, frame by frame as the cache must hold them."""
    latents = policy.encoders.image.encode(frames.flatten(0, 1))
    return latents.view(*frames.shape[:2], *latents.shape[1:])


def _folders(cache: Path) -> list[Path]:
    return sorted(p for p in cache.iterdir() if p.is_dir())


def test_the_cache_serves_each_samples_own_frames_and_the_same_loss(dataset_root, vae_dir, tmp_path):
    meta = _meta(dataset_root)
    policy = _policy(meta, vae_dir, tmp_path / "cache", latent_cache_dtype="float32")
    batch = _all_samples(dataset_root, policy.config)
    frames = batch[policy.config.camera_key]  # (30, 3, 3, 32, 32)
    assert batch["observation.image_is_pad"].any()  # some future frames are clamped to their episode's end
    encoded = _encoded(policy, frames)

    cached = policy.inputs.sample_latents(batch).image  # builds the cache on first use
    (folder,) = _folders(tmp_path / "cache")
    assert (folder / COMPLETE).is_file() and policy.inputs.latent_cache.store.folder == folder
    torch.testing.assert_close(cached, encoded, rtol=1e-5, atol=1e-5)  # per sample, per frame, incl. clamped ones

    torch.manual_seed(3)
    with_cache, info = policy.forward(batch)
    plain = PadPolicy(_config(meta, vae_dir, None), dataset_stats=meta.stats, dataset_meta=meta)
    plain.load_state_dict(policy.state_dict())
    assert plain.inputs.latent_cache is None
    torch.manual_seed(3)
    without, info_plain = plain.forward(batch)
    torch.testing.assert_close(with_cache, without, rtol=1e-5, atol=1e-6)
    assert info["image_loss"] == pytest.approx(info_plain["image_loss"], rel=1e-5)

    # float16 storage: the same latents to float16 precision, another cache (dtype is in the key)
    half = _policy(meta, vae_dir, tmp_path / "cache", latent_cache_dtype="float16")
    torch.testing.assert_close(half.inputs.sample_latents(batch).image, encoded, rtol=2e-3, atol=2e-3)
    assert len(_folders(tmp_path / "cache")) == 2
    half.load_state_dict(policy.state_dict())
    torch.manual_seed(3)
    assert half.forward(batch)[0].item() == pytest.approx(without.item(), rel=1e-3)


def test_it_never_serves_a_mismatched_frame(dataset_root, vae_dir, tmp_path):
    meta = _meta(dataset_root)
    policy = _policy(meta, vae_dir, tmp_path / "cache")
    batch = _all_samples(dataset_root, policy.config)
    _ = policy.inputs.sample_latents(batch).image
    key = policy.config.camera_key

    shifted = dict(batch, index=batch["index"] + 1)  # an off-by-one index
    with pytest.raises(LatentCacheError, match="not the ones the latent cache"):
        _ = policy.inputs.sample_latents(shifted).image
    other_episode = dict(batch, episode_index=(batch["episode_index"] + 1) % 3)  # other episode bounds
    with pytest.raises(LatentCacheError, match="not the ones the latent cache"):
        _ = policy.inputs.sample_latents(other_episode).image
    swapped = batch[key].clone()
    swapped[0, 1] = swapped[1, 2]  # one future frame of one sample replaced by another frame
    with pytest.raises(LatentCacheError, match="1 of 90 frames"):
        _ = policy.inputs.sample_latents(dict(batch, **{key: swapped})).image
    augmented = (batch[key] * 0.9).clamp(0, 1)  # image transforms: the frames are not the stored ones
    with pytest.raises(LatentCacheError, match="image_transforms"):
        _ = policy.inputs.sample_latents(dict(batch, **{key: augmented})).image

    # a tampered store is caught too
    store = policy.inputs.latent_cache.store
    thumbs = np.load(store.folder / "thumbnails.npy", mmap_mode="r+")
    thumbs[5] = 0
    thumbs.flush()
    fresh = _policy(meta, vae_dir, tmp_path / "cache")
    with pytest.raises(LatentCacheError, match="frame 5"):
        _ = fresh.inputs.sample_latents(batch).image

    # execution never touches the cache; a batch that is no dataset sample is encoded
    executing = _policy(meta, vae_dir, tmp_path / "cache").eval()
    executing.select_action(observation(executing.config, image_hw=(32, 32)))
    no_index = {k: v for k, v in batch.items() if k not in ("index", "episode_index")}
    torch.testing.assert_close(executing.inputs.sample_latents(no_index).image, _encoded(policy, batch[key]))
    assert executing.inputs.latent_cache.store is None


def test_the_key_names_dataset_camera_size_encoder_and_dtype(dataset_root, vae_dir, tmp_path):
    from lerobot_pad.model.image_encoders import load_image_encoder

    meta = _meta(dataset_root)
    config = _config(meta, vae_dir, tmp_path / "cache")

    def key(config, vae=vae_dir, meta=meta):
        encoder = load_image_encoder(config.image_encoder, str(vae), config.image_size)
        return cache_key(config, meta, encoder)

    base = key(config)
    assert base == key(_config(meta, vae_dir, tmp_path / "other", n_future_frames=3))  # not in the key
    other_weights = save_tiny_vae(tmp_path / "vae-seed1", seed=1)
    changed = {
        "vae weights": key(config, vae=other_weights),
        "image_size": key(_config(meta, vae_dir, None, image_size=64)),
        "dtype": key(_config(meta, vae_dir, None, latent_cache_dtype="float32")),
    }
    camera = _config(meta, vae_dir, None)
    camera.image_feature = "observation.images.wrist"  # a second camera (the toy dataset has one)
    changed["camera"] = key(camera)
    copy = tmp_path / "copy"
    import shutil

    shutil.copytree(dataset_root, copy)
    changed["dataset root"] = key(config, meta=_meta(copy))
    for name, other in changed.items():
        assert store_folder(tmp_path, other, "x") != store_folder(tmp_path, base, "x"), name
    assert base["encoder"]["weights"] != changed["vae weights"]["encoder"]["weights"]

    # the same VAE folder re-saved with other weights: another cache, never the old one
    vae = save_tiny_vae(tmp_path / "vae", seed=0)
    policy = _policy(meta, vae, tmp_path / "cache")
    first = open_latent_cache(policy.config, meta, policy.encoders.image)
    save_tiny_vae(vae, seed=2)
    policy = _policy(meta, vae, tmp_path / "cache")
    second = open_latent_cache(policy.config, meta, policy.encoders.image)
    assert first.folder != second.folder
    assert not np.allclose(first.latents, second.latents)


def test_auto_is_on_for_both_encoders_and_its_folder(dataset_root, vae_dir, tmp_path, monkeypatch):
    meta = _meta(dataset_root)
    monkeypatch.setenv("LEROBOT_PAD_LATENT_CACHE", str(tmp_path / "auto"))
    assert cache_root(_config(meta, vae_dir, "auto")) == tmp_path / "auto"
    assert cache_root(_config(meta, vae_dir, "off")) is None
    assert cache_root(_config(meta, vae_dir, None, image_encoder="pixels")) is None
    assert cache_root(_config(meta, vae_dir, "auto", image_encoder="pixels")) == tmp_path / "auto"
    assert cache_root(_config(meta, vae_dir, str(tmp_path / "mine"), image_encoder="pixels")) == tmp_path / "mine"
    monkeypatch.delenv("LEROBOT_PAD_LATENT_CACHE")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache_root(_config(meta, vae_dir, "auto")) == tmp_path / "xdg" / "lerobot_pad" / "latents"
    assert _config(meta, vae_dir, "auto").latent_cache == "auto"
    from lerobot_pad.configuration_pad import PadConfig

    default = PadConfig(device="cpu")  # the CPU presets' pixels encoder
    assert default.latent_cache == "auto" and default.image_encoder == "pixels"
    # on: LeRobot loads only the current observation frame; the true k+1 are still known
    assert default.observation_delta_indices is None and default.frame_delta_indices == [0, 4, 8, 12]
    assert PadConfig(device="cpu", latent_cache="off").observation_delta_indices == [0, 4, 8, 12]
    with pytest.raises(ValueError, match="latent_cache_dtype"):
        _config(meta, vae_dir, None, latent_cache_dtype="bfloat16")


def test_rebuilt_when_the_dataset_changes(vae_dir, tmp_path):
    root = tmp_path / "toy"
    make_toy_dataset(root, episodes=2, length=10, image_size=32, seed=0)
    meta = _meta(root)
    policy = _policy(meta, vae_dir, tmp_path / "cache", latent_cache_dtype="float32")
    batch = _all_samples(root, policy.config)
    _ = policy.inputs.sample_latents(batch).image

    make_toy_dataset(root, episodes=2, length=10, image_size=32, seed=1, overwrite=True)  # same size, new frames
    meta = _meta(root)
    policy = _policy(meta, vae_dir, tmp_path / "cache", latent_cache_dtype="float32")
    batch = _all_samples(root, policy.config)
    served = policy.inputs.sample_latents(batch).image
    assert len(_folders(tmp_path / "cache")) == 2
    frames = batch[policy.config.camera_key]
    expected = _encoded(policy, frames)
    torch.testing.assert_close(served, expected, rtol=1e-5, atol=1e-5)


# --- concurrency and interruption (real processes) ---------------------------------------------------
BUILDER = textwrap.dedent(
    """
    import sys, time, torch
    from lerobot_pad.latents.store import open_or_build

    root, n, delay = sys.argv[1], int(sys.argv[2]), float(sys.argv[3])

    def fill(writer):
        print("building", flush=True)
        for i in range(n):
            frames = torch.full((1, 3, 8, 8), i / n)
            writer.add(frames, torch.full((1, 4, 2, 2), float(i)))
            if i == n // 2:
                print("half", flush=True)
            time.sleep(delay)

    store = open_or_build(root, {"test": 1}, "toy", n, (4, 2, 2), "float32", fill, print)
    assert [float(x) for x in store.latents[:, 0, 0, 0]] == list(range(n))
    print("ok", store.folder, flush=True)
    """
)


def _builder(root: Path, n: int, delay: float) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=f"{ROOT}{os.pathsep}{os.environ.get('PYTHONPATH', '')}")
    return subprocess.Popen([sys.executable, "-c", BUILDER, str(root), str(n), str(delay)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env)


def test_two_processes_building_at_once_give_one_cache(tmp_path):
    procs = [_builder(tmp_path, 20, 0.15) for _ in range(2)]  # a 3 s build: the second starts while it runs
    outs = [p.communicate(timeout=120) for p in procs]
    assert all(p.returncode == 0 for p in procs), outs
    logs = [out for out, _ in outs]
    assert sum("building" in log.splitlines() for log in logs) == 1, logs
    assert sum("was built by another process" in log for log in logs) == 1, logs
    (folder,) = _folders(tmp_path)
    assert open_store(folder, {"test": 1}) is not None
    assert not list(tmp_path.glob("*.partial-*"))


def _stop_halfway(proc, sig):
    """Sends `sig` to a builder once it has written half of its frames; returns it, ended."""
    for line in proc.stdout:
        if line.startswith("half"):
            break
    proc.send_signal(sig)
    proc.wait(timeout=30)
    return proc


def test_a_killed_build_leaves_nothing_served(tmp_path):
    _stop_halfway(_builder(tmp_path, 40, 0.1), signal.SIGKILL)
    folder = store_folder(tmp_path, {"test": 1}, "toy")
    assert not folder.exists() and open_store(folder, {"test": 1}) is None
    assert len(list(tmp_path.glob("*.partial-*"))) == 1  # the cut-off build's files, never served
    rebuilt = _builder(tmp_path, 6, 0.0)  # the next build cleans up and completes
    out, err = rebuilt.communicate(timeout=120)
    assert rebuilt.returncode == 0 and "building" in out.splitlines(), err
    assert not list(tmp_path.glob("*.partial-*")) and open_store(folder, {"test": 1}) is not None

    # Ctrl-C (KeyboardInterrupt) during a build: its partial files are removed at once
    other = tmp_path / "interrupted"
    proc = _stop_halfway(_builder(other, 40, 0.1), signal.SIGINT)
    assert proc.returncode != 0
    assert not [p for p in other.iterdir() if p.is_dir()]


def _run(cmd: list[str], env: dict, cwd: Path, background: bool = False):
    env = dict(os.environ, HF_HUB_OFFLINE="1", WANDB_MODE="disabled", TOKENIZERS_PARALLELISM="false", **env)
    env.pop("PYTEST_CURRENT_TEST", None)
    env["PYTHONPATH"] = f"{ROOT}{os.pathsep}{env.get('PYTHONPATH', '')}"
    if background:
        return subprocess.Popen(cmd, cwd=cwd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    result = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=600, check=False)
    assert result.returncode == 0, f"{' '.join(cmd)}\n{result.stdout[-3000:]}\n{result.stderr[-6000:]}"
    return result.stdout + result.stderr


def test_cache_latents_command_run_twice_at_once(dataset_root, vae_dir, tmp_path):
    cache = tmp_path / "cache"
    cmd = [sys.executable, "-m", "lerobot_pad.cli.cache_latents", f"--dataset.repo_id={TOY_REPO_ID}",
           f"--dataset.root={dataset_root}", "--policy.type=pad", "--policy.image_encoder=sd-vae",
           f"--policy.vae={vae_dir}", "--policy.image_size=32", f"--policy.latent_cache={cache}",
           "--policy.device=cpu", "--policy.push_to_hub=false", "--batch_size=4"]
    procs = [_run(cmd, {}, tmp_path, background=True) for _ in range(2)]
    logs = [p.communicate(timeout=300)[0] for p in procs]
    assert all(p.returncode == 0 for p in procs), logs
    assert sum("encoding 30 frames" in log for log in logs) == 1, logs
    (folder,) = _folders(cache)
    assert all(f"latent cache: {folder}" in log for log in logs)
    # the command's cache is the one training uses (same key)
    meta = _meta(dataset_root)
    policy = _policy(meta, vae_dir, cache)
    assert open_latent_cache(policy.config, meta, policy.encoders.image).folder == folder


def test_lerobot_train_builds_and_uses_the_cache(dataset_root, vae_dir, tmp_path):
    """A real lerobot-train run with image_encoder=sd-vae and the default latent_cache="auto"."""
    cache = tmp_path / "auto"
    cmd = [str(BIN / "lerobot-train"), "--policy.type=pad", "--policy.image_encoder=sd-vae", f"--policy.vae={vae_dir}",
           "--policy.image_size=32", "--policy.model_size=tiny", "--policy.depth=2", "--policy.hidden_size=64",
           "--policy.num_heads=2", "--policy.patch_size=2", "--policy.n_future_frames=2", "--policy.device=cpu",
           "--policy.push_to_hub=false", f"--dataset.repo_id={TOY_REPO_ID}", f"--dataset.root={dataset_root}",
           "--num_workers=0", "--batch_size=4", "--log_freq=1", "--steps=3",
           "--save_freq=3", f"--output_dir={tmp_path / 'run'}"]
    log = _run(cmd, {"LEROBOT_PAD_LATENT_CACHE": str(cache)}, tmp_path)
    assert "PAD latent cache: encoding 30 frames of observation.image" in log
    (folder,) = _folders(cache)
    assert f"PAD latent cache: {folder} (30 frames" in log  # opened by the training forward
    assert json.loads((folder / "key.json").read_text())["key"]["dataset"]["root"] == str(dataset_root.resolve())
    assert "step:3" in log.replace(" ", "") or "step: 3" in log
    # a second run reuses it without encoding
    log = _run([*cmd[:-1], f"--output_dir={tmp_path / 'run2'}"], {"LEROBOT_PAD_LATENT_CACHE": str(cache)}, tmp_path)
    assert "encoding 30 frames" not in log and f"PAD latent cache: {folder} (30 frames" in log
