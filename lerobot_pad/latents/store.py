"""An on-disk store of encoded frames (latents) of a frozen image encoder: tensors only.

One store per (dataset, camera, resolution, encoder, dtype), in a folder named after a hash of that key:

    <root>/<label>--<hash>/          served only when complete (created by an atomic rename)
        latents.npy                  (total_frames, C, h, w) float16 / float32, memory-mapped
        thumbnails.npy               (total_frames, c, 8, 8) float16: each frame (c channels) average-pooled
        key.json                     the full key, compared on every open
        COMPLETE                     written last, before the rename
    <root>/<label>--<hash>.lock      fcntl lock: one builder at a time, the others wait and then read
    <root>/<label>--<hash>.partial-* a build in progress (or cut off: removed by the next builder)

Any change of the key gives another folder, so a store is never served for another dataset, camera,
image size, encoder or dtype. Serving also compares the thumbnails of the frames the data loader decoded
with the stored ones (`LatentStore.check`), which catches a wrong frame index or changed files the key
missed. What the frames are (a LeRobotDataset) is not known here: the builder gives them to `LatentWriter`.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import os
import shutil
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F  # noqa: N812
from torch import Tensor, nn

FORMAT = 1  # bump when the layout or the latents' meaning changes
THUMBNAIL = 8  # side of the per-frame check picture
# Largest |stored - served| thumbnail value (images in [0, 1]) still taken as the same frame: float16
# rounding and decoder noise are far below it; two frames of a moving scene differ by more somewhere.
THUMBNAIL_TOLERANCE = 2 / 255
DTYPES = {"float16": np.float16, "float32": np.float32}
COMPLETE = "COMPLETE"


class LatentCacheError(RuntimeError):
    """A latent cache that cannot be served (mismatched frames, bad files)."""


def thumbnails(frames: Tensor) -> Tensor:
    """(N, c, H, W) in [0, 1] -> (N, c, 8, 8) float32 block means: what a stored frame is checked by."""
    return F.adaptive_avg_pool2d(frames.float(), THUMBNAIL)


def module_fingerprint(module: nn.Module) -> str:
    """sha256 of every tensor of a module's state dict (names, dtypes, shapes and values)."""
    digest = hashlib.sha256()
    for name, tensor in sorted(module.state_dict().items()):
        t = tensor.detach().cpu().contiguous()
        digest.update(f"{name}|{t.dtype}|{tuple(t.shape)}".encode())
        digest.update(t.view(torch.uint8).numpy().tobytes() if t.numel() else b"")
    return digest.hexdigest()


def key_hash(key: dict) -> str:
    return hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:20]


def _slug(text: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in text)[:60]


class LatentStore:
    """A complete store opened read-only: latents and thumbnails indexed by the dataset's global frame index."""

    def __init__(self, folder: Path):
        self.folder = folder
        self.key = json.loads((folder / "key.json").read_text())["key"]
        self.latents = np.load(folder / "latents.npy", mmap_mode="r")  # (N, C, h, w)
        self.thumbnails = np.load(folder / "thumbnails.npy", mmap_mode="r")  # (N, 3, t, t)
        if len(self.latents) != len(self.thumbnails):
            raise LatentCacheError(f"The latent cache {folder} is inconsistent; delete the folder to rebuild it.")

    def __len__(self) -> int:
        return len(self.latents)

    @property
    def nbytes(self) -> int:
        return int(self.latents.nbytes + self.thumbnails.nbytes)

    def _rows(self, array: np.ndarray, indices: Tensor) -> Tensor:
        flat = indices.reshape(-1).cpu().numpy()
        if flat.size and (flat.min() < 0 or flat.max() >= len(self)):
            raise LatentCacheError(
                f"Frame index {int(flat.max())} is outside the latent cache {self.folder} ({len(self)} frames): "
                "the cache is not this dataset's; delete the folder to rebuild it."
            )
        rows = torch.from_numpy(np.ascontiguousarray(array[flat]))
        return rows.view(*indices.shape, *rows.shape[1:])

    def gather(self, indices: Tensor) -> Tensor:
        """indices (...) global frame indices -> latents (..., C, h, w) float32 on the CPU."""
        return self._rows(self.latents, indices).float()

    def check(self, indices: Tensor, frames: Tensor) -> None:
        """Raises LatentCacheError unless `frames` (..., c, H, W) are the stored frames at `indices` (...)."""
        expected = self._rows(self.thumbnails, indices).float()
        got = thumbnails(frames.reshape(-1, *frames.shape[-3:])).cpu().half().float().view_as(expected)
        error = (got - expected).abs().flatten(indices.ndim).amax(-1)  # (...)
        bad = error > THUMBNAIL_TOLERANCE
        if bad.any():
            where = bad.nonzero()[0].tolist()
            raise LatentCacheError(
                f"The frames of this batch are not the ones the latent cache {self.folder} holds for them "
                f"(frame {int(indices[tuple(where)])}, thumbnail differs by {error.max().item():.3f}; "
                f"{int(bad.sum())} of {bad.numel()} frames). With image transforms "
                "(--dataset.image_transforms.enable=true) or a visual normalisation other than IDENTITY, set "
                "--policy.latent_cache=off: the cache holds the untransformed frames. Otherwise the dataset "
                "files changed without the cache noticing: delete that folder to rebuild the cache."
            )


class LatentWriter:
    """Fills a store being built, in frame order; the builder feeds it (frames, latents) batches."""

    def __init__(self, folder: Path, n_frames: int, latent_shape: tuple[int, ...], dtype: str, frame_channels: int = 3):
        self.n_frames, self.filled = n_frames, 0
        self.latents = np.lib.format.open_memmap(
            folder / "latents.npy", mode="w+", dtype=DTYPES[dtype], shape=(n_frames, *latent_shape)
        )
        self.thumbnails = np.lib.format.open_memmap(
            folder / "thumbnails.npy", mode="w+", dtype=np.float16, shape=(n_frames, frame_channels, THUMBNAIL, THUMBNAIL)
        )

    def add(self, frames: Tensor, latents: Tensor) -> None:
        """frames (n, c, H, W) in [0, 1] and their latents (n, C, h, w): the next n frames."""
        n = frames.shape[0]
        if latents.shape[0] != n or tuple(latents.shape[1:]) != self.latents.shape[1:]:
            raise ValueError(f"latents {tuple(latents.shape)} do not fit {n} frames of {self.latents.shape[1:]}")
        if self.filled + n > self.n_frames:
            raise ValueError(f"more than the {self.n_frames} frames the store was made for")
        end = self.filled + n
        self.latents[self.filled : end] = latents.detach().float().cpu().numpy()
        self.thumbnails[self.filled : end] = thumbnails(frames).cpu().numpy()
        self.filled = end

    def close(self) -> None:
        if self.filled != self.n_frames:
            raise LatentCacheError(f"the builder wrote {self.filled} of {self.n_frames} frames")
        for array in (self.latents, self.thumbnails):
            array.flush()
        del self.latents, self.thumbnails


@contextlib.contextmanager
def _locked(path: Path) -> Iterator[None]:
    with open(path, "a+") as f:
        fcntl.flock(f, fcntl.LOCK_EX)  # released by the OS if this process dies
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def _fsync_dir(folder: Path) -> None:
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def store_folder(root: Path, key: dict, label: str) -> Path:
    return Path(root) / f"{_slug(label)}--{key_hash(key)}"


def open_store(folder: Path, key: dict) -> LatentStore | None:
    """The complete store at `folder` if its key is `key`, else None (never a partial one)."""
    if not (folder / COMPLETE).is_file() or not (folder / "key.json").is_file():
        return None
    store = LatentStore(folder)
    if store.key != key:
        raise LatentCacheError(
            f"The latent cache {folder} was built for another key (a hash collision or an edited key.json); "
            "delete the folder to rebuild it."
        )
    return store


def open_or_build(
    root: str | Path,
    key: dict,
    label: str,
    n_frames: int,
    latent_shape: tuple[int, ...],
    dtype: str,
    fill: Callable[[LatentWriter], None],
    log: Callable[[str], None] = print,
    frame_channels: int = 3,
) -> LatentStore:
    """The store for `key` under `root`, built by `fill(writer)` if there is none yet.

    Safe with several processes: one builds under the lock into a partial folder that is renamed into
    place when complete; the others wait on the lock, then open it. A build cut off (killed, an error)
    leaves only a partial folder, never served and removed by the next build.
    """
    if dtype not in DTYPES:
        raise ValueError(f"Unknown latent cache dtype {dtype!r}: choose one of {list(DTYPES)}.")
    folder = store_folder(root, key, label)
    store = open_store(folder, key)
    if store is not None:
        return store
    folder.parent.mkdir(parents=True, exist_ok=True)
    with _locked(folder.with_name(folder.name + ".lock")):
        store = open_store(folder, key)  # another process built it while this one waited
        if store is not None:
            log(f"PAD latent cache: {folder} was built by another process")
            return store
        for stale in folder.parent.glob(folder.name + ".partial-*"):  # cut-off builds (the lock is ours)
            shutil.rmtree(stale, ignore_errors=True)
        if folder.exists():  # incomplete without a marker: not ours to trust
            shutil.rmtree(folder)
        partial = folder.with_name(f"{folder.name}.partial-{os.getpid()}")
        partial.mkdir()
        try:
            writer = LatentWriter(partial, n_frames, latent_shape, dtype, frame_channels)
            fill(writer)
            writer.close()
            (partial / "key.json").write_text(json.dumps({"key": key, "hash": key_hash(key)}, indent=1, sort_keys=True))
            for name in ("latents.npy", "thumbnails.npy", "key.json"):
                with open(partial / name, "rb+") as f:
                    os.fsync(f.fileno())
            (partial / COMPLETE).write_text(f"{n_frames} frames\n")
            _fsync_dir(partial)
            os.rename(partial, folder)  # atomic: the store appears complete or not at all
            _fsync_dir(folder.parent)
        except BaseException:
            shutil.rmtree(partial, ignore_errors=True)
            raise
    return LatentStore(folder)
