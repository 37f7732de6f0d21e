"""The LeRobotDataset side of the latent cache: what identifies a dataset's frames, which stored frames a
training sample holds, encoding every stored frame once (the encoder is a callable given by the caller;
the store is lerobot_pad.latents.store), and a vector column (observation.state) read once."""

from __future__ import annotations

import hashlib
import logging
from collections.abc import Callable, Sequence
from pathlib import Path

import torch
from torch import Tensor
from tqdm import tqdm


def _files_digest(root: Path) -> str:
    """A fingerprint of the stored frames: (path, size, mtime) of every data and video file, and the
    contents of meta/info.json. Rewriting or replacing a file changes it; reading does not."""
    digest = hashlib.sha256()
    info = root / "meta" / "info.json"
    if info.is_file():
        digest.update(info.read_bytes())
    for sub in ("data", "videos", "meta/episodes"):
        for path in sorted((root / sub).rglob("*")):
            if path.is_file():
                stat = path.stat()
                digest.update(f"{path.relative_to(root)}|{stat.st_size}|{stat.st_mtime_ns}\n".encode())
    return digest.hexdigest()[:20]


def dataset_identity(meta) -> dict:
    """The part of a latent cache's key that names the dataset (a LeRobotDatasetMetadata)."""
    root = Path(meta.root).resolve()
    return {
        "repo_id": meta.repo_id,
        "root": str(root),
        "total_frames": int(meta.total_frames),
        "total_episodes": int(meta.total_episodes),
        "files": _files_digest(root),
    }


class EpisodeBounds:
    """The stored frames a training sample holds: LeRobot's delta frames are the anchor's global index plus
    each delta, clamped to the anchor's episode [dataset_from_index, dataset_to_index - 1]
    (LeRobotDataset._get_query_indices; the frames out of the episode are flagged `<key>_is_pad`)."""

    def __init__(self, meta):
        episodes = meta.episodes
        ids = torch.as_tensor(episodes["episode_index"], dtype=torch.long)
        n = int(ids.max()) + 1 if len(ids) else 0
        self.start = torch.full((n,), -1, dtype=torch.long)
        self.end = torch.full((n,), -1, dtype=torch.long)
        self.start[ids] = torch.as_tensor(episodes["dataset_from_index"], dtype=torch.long)
        self.end[ids] = torch.as_tensor(episodes["dataset_to_index"], dtype=torch.long)

    def frame_indices(self, index: Tensor, episode_index: Tensor, deltas: Sequence[int]) -> Tensor:
        """index, episode_index (B,) of the anchors -> (B, T) global frame indices, one per delta."""
        index = index.reshape(-1).long().cpu()
        episode = episode_index.reshape(-1).long().cpu()
        if episode.numel() and (episode.min() < 0 or episode.max() >= len(self.start)):
            raise ValueError(f"episode index {int(episode.max())} is not in the dataset ({len(self.start)} episodes)")
        start, end = self.start[episode, None], self.end[episode, None]
        query = index[:, None] + torch.as_tensor(list(deltas), dtype=torch.long)[None]
        return torch.maximum(start, torch.minimum(end - 1, query))


def encode_dataset_frames(
    meta,
    sinks: dict[str, tuple[Callable[[Tensor], Tensor], Callable[[Tensor, Tensor], None]]],
    batch_size: int = 32,
    num_workers: int = 0,
) -> None:
    """Every stored frame of each camera of `sinks` ({camera: (encode, add)}), in global index order, in
    one pass over the dataset (each stored row decoded once, whatever the number of cameras):
    `add(frames, encode(frames))` with frames (n, 3, H, W) in [0, 1] as LeRobotDataset decodes them (no
    transforms) and their latents."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    dataset = LeRobotDataset(meta.repo_id, root=meta.root, revision=getattr(meta, "revision", None))
    if missing := [key for key in sinks if key not in dataset.meta.camera_keys]:
        raise KeyError(f"{missing} are not cameras of the dataset {dataset.meta.camera_keys}.")
    if dataset.num_frames != meta.total_frames:
        raise ValueError(f"the dataset has {dataset.num_frames} frames, its metadata {meta.total_frames}")
    loader = torch.utils.data.DataLoader(
        dataset, batch_size=batch_size, shuffle=False, num_workers=num_workers, generator=torch.Generator()
    )
    expected, names = 0, ", ".join(sinks)
    logging.info("PAD latent cache: encoding %d frames of %s (%s)", dataset.num_frames, names, meta.repo_id)
    with tqdm(total=dataset.num_frames, desc=f"encoding {names}", unit="frame") as bar:
        for item in loader:
            index = item["index"].reshape(-1)
            if not torch.equal(index, torch.arange(expected, expected + len(index))):
                raise ValueError(
                    f"the dataset's frames are not stored in global index order from 0 (frame {expected} has "
                    f"index {int(index[0])}): a latent cache cannot index them."
                )
            for key, (encode, add) in sinks.items():
                add(item[key], encode(item[key]))
            expected += len(index)
            bar.update(len(index))


def read_column(meta, key: str) -> Tensor:
    """The stored values of a vector feature (e.g. observation.state) of every frame, (total_frames, D),
    in global index order, as LeRobot stores them (unnormalised), read once from the parquet files."""
    from lerobot_pad.compat import load_nested_dataset

    if key not in meta.features:
        raise KeyError(f"{key!r} is not a feature of the dataset {sorted(meta.features)}.")
    table = load_nested_dataset(Path(meta.root) / "data").select_columns(["index", key]).with_format("torch")[:]
    index, values = table["index"].reshape(-1), table[key]
    if len(index) != meta.total_frames or not torch.equal(index, torch.arange(len(index))):
        raise ValueError(
            f"the dataset's {key} rows are not its {meta.total_frames} frames in global index order from 0: "
            "they cannot be indexed by frame."
        )
    return values.float().reshape(len(index), -1)
