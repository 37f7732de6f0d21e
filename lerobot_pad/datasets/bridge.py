"""BridgeData-v2 raw release -> LeRobotDataset (v3): one episode per trajectory, one frame per observation.

Input: the folder above the release's four levels (`<root>/<4 folders>/<YYYY-MM-DD_HH-MM-SS>/raw/
traj_group*/traj*/`), or any folder under it: every folder holding `raw/` is a collection, found at any
depth; collections with "lmdb" in their name are skipped, as the official scripts do (rail-berkeley/
bridge_data_v2 data_processing/bridgedata_raw_to_numpy.py and the TFDS builder
rlds_converters/bridge_dataset/bridge_dataset_dataset_builder.py of kvablack/dlimp, both read for facts).

A trajectory is read as those scripts read it, more strictly checked:
- frames: `<camera>/im_<t>.jpg`, t = 0..T-1 without gaps (--camera, default images0), decoded RGB;
  `obs_dict.pkl["full_state"]` (T, 7): x y z roll pitch yaw gripper; `policy_out.pkl`: T-1 actions
  (dicts with "actions", or bare arrays in older data): delta xyz, delta roll/pitch/yaw, gripper absolute.
- alignment (the TFDS builder's): observation t with action t, a zero action appended to the last
  observation, so T frames. Data recorded before 2021-07-23 (the dated folder's name) has one step of
  camera latency: its first observation (image and state) and last action are dropped, T-1 frames.
- instruction: the first non-empty line of lang.txt that does not contain "confidence" (the lines
  after the instruction hold the labeller's confidence); no lang.txt: the empty instruction. Every
  instruction line is kept in meta/bridge_sources.jsonl.
- skipped, never fatal: missing pickles and counts that disagree (images, states, actions + 1), as the
  official scripts skip them; frames that do not decode or are not RGB (the official scripts crash);
  fewer than two frames; pickles that hold anything but numpy arrays, numbers, strings and containers. Pickles are read by a restricted unpickler that imports nothing else; agent_data.pkl
  (ROS message classes) is never opened.

Output (LeRobot 0.4.4, fps 5, robot_type widowx): `observation.image` (the camera, (H, W, 3); native
size, or squashed to SxS with Lanczos as the official numpy converter squashes, --image_size S),
`observation.state` (7), `action` (7), the instruction as task, and `pose_is_pad` (bool (1,),
`lerobot_pad.features.POSE_IS_PAD`). "Video only" (--video_only) = the pose modality is marked padding:
pose_is_pad True, observation.state and action zeros of their sizes. The zero placeholders keep the
features LeRobot (stats, train loop) and PAD (which pads and masks the pose token of such frames) need,
so both read a video-only dataset unchanged. The episodes are the same in both modes. Next to LeRobot's
files, meta/ holds:
- bridge_conversion.json: the settings (camera, image size, video only, storage); a rerun must match.
- bridge_sources.jsonl: one line per episode, in order: episode_index, the raw trajectory path relative
  to --raw_dir, frames, latency shift, instruction(s). A rerun skips the trajectories listed there.
- bridge_skipped.jsonl: the trajectories (and collections) the last run did not convert, with a kind
  and the reason; the report printed at the end lists them too.

Resuming: trajectories are taken in natural path order; rerunning the same command converts those not
yet in bridge_sources.jsonl (skipped ones are examined again), so an interrupted and resumed conversion
ends with the dataset an uninterrupted one writes. Ctrl-C or SIGTERM stops after the episode being
written and leaves a dataset that loads; only SIGKILL can leave a broken one. Worker processes read and
decode trajectories; the main process alone writes.

Speed: LeRobot's writer is the bottleneck, not reading (about 6 ms of CPU per frame to decode and
squash a 640x480 JPEG). Measured on 2 busy cores: PNG frames (the default) about 10 frames/s at 256 px
and 4 frames/s at native size; --encode_videos (AV1, what the full release needs: PNG frames of
2M frames at 256 px take hundreds of GB) about 28 frames/s at 256 px.

Bridge already in LeRobot format: community copies on the Hub (256 px, 5 fps, often empty task
strings) can be used directly. A v3 copy (meta/info.json `"codebase_version": "v3.0"`) trains as it is:
`lerobot-train --dataset.repo_id=<user>/<copy> --dataset.root=<folder>`, choosing its camera with
`--policy.image_feature=<key>` when it has several. A v2.1 copy goes through LeRobot's own converter,
in place (the old files are kept as `<name>_old`):
`python -m lerobot.datasets.v30.convert_dataset_v21_to_v30 --repo-id=<user>/<copy> --root=<parent>
--push-to-hub=false`, where `<parent>/<user>/<copy>` is the local copy (without --root it downloads
from the Hub). A v2.0 copy first needs an earlier LeRobot release's
lerobot.datasets.v21.convert_dataset_v20_to_v21 (0.4.4 ships none). To use such a copy as
video-only data for PAD (no pose, no action), pass it as a --video source of lerobot-pad-mix-datasets,
which writes its frames with pose_is_pad True (zero state and action) mixed with robot data; a dataset
of this converter can go there too.
"""

from __future__ import annotations

import _compat_pickle
import itertools
import json
import logging
import multiprocessing
import os
import pickle
import re
import shutil
import signal
import time
from collections import Counter, deque
from collections.abc import Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from contextlib import closing
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.utils.constants import ACTION, HF_LEROBOT_HOME, OBS_IMAGE, OBS_STATE
from PIL import Image
from tqdm import tqdm

from lerobot_pad.atomic import write_text
from lerobot_pad.compat import finish_dataset, resume_dataset
from lerobot_pad.datasets.interrupts import InterruptGuard
from lerobot_pad.datasets.writing import existing_info, feature_signature, open_local, save_episode
from lerobot_pad.features import POSE_IS_PAD

FPS = 5
ROBOT_TYPE = "widowx"
DEFAULT_REPO_ID = "local/bridge_data_v2"
DEFAULT_CAMERA = "images0"
POSE_NAMES = ["x", "y", "z", "roll", "pitch", "yaw", "gripper"]
POSE_DIM = len(POSE_NAMES)
LATENCY_FIXED_ON = datetime(2021, 7, 23)  # data recorded before this date has one step of camera latency
DATE_FORMAT = "%Y-%m-%d_%H-%M-%S"
SETTINGS_FILE = "meta/bridge_conversion.json"
SOURCES_FILE = "meta/bridge_sources.jsonl"
SKIPPED_FILE = "meta/bridge_skipped.jsonl"
IMAGE_WRITER_THREADS = 4

logger = logging.getLogger(__name__)


class BridgeError(RuntimeError):
    """A problem with the converter's input or output folder, with a message that says how to fix it."""


class DatasetMismatchError(BridgeError):
    """The output folder holds something this run must not append to."""


class TrajectorySkipped(Exception):  # noqa: N818  (a skip, not an error)
    """A trajectory that cannot be converted; `kind` groups the reasons in reports."""

    def __init__(self, kind: str, reason: str):
        super().__init__(reason)
        self.kind = kind
        self.reason = reason


# --- Finding trajectories ---------------------------------------------------------------------------


@dataclass(frozen=True)
class TrajectorySource:
    """One raw trajectory folder; `name` (its path relative to --raw_dir) identifies it across runs."""

    path: Path
    name: str
    latency_shift: bool


@dataclass(frozen=True)
class Skip:
    """A trajectory or collection folder left out, and why."""

    name: str
    kind: str
    reason: str


def natural_key(name: str) -> list[Any]:
    """Sort key that orders traj2 before traj10 (`re.split` alternates text and digits)."""
    return [int(part) if i % 2 else part for i, part in enumerate(re.split(r"(\d+)", name))]


def _collection_folders(raw_dir: Path) -> Iterator[Path]:
    """Folders holding `raw/`, at any depth under `raw_dir`; never descends into a collection. Symlinked
    folders are followed, each real folder visited once (a link cycle ends the walk there)."""
    pending, visited = [raw_dir], set()
    while pending:
        folder = pending.pop()
        identity = (info := folder.stat()).st_dev, info.st_ino
        if identity in visited:
            continue
        visited.add(identity)
        if (folder / "raw").is_dir():
            yield folder
            continue
        with os.scandir(folder) as entries:
            pending.extend(Path(entry.path) for entry in entries if entry.is_dir())


def find_trajectories(raw_dir: str | Path) -> tuple[list[TrajectorySource], list[Skip]]:
    """The trajectories under `raw_dir` in natural path order, and the collections left out.

    Raises:
        BridgeError: `raw_dir` is not a folder.
    """
    raw_dir = Path(raw_dir).resolve()  # "." has a name too
    if not raw_dir.is_dir():
        raise BridgeError(f"--raw_dir {raw_dir} is not a folder; pass the folder holding the raw release.")
    sources, skips = [], []
    for folder in _collection_folders(raw_dir):
        name = folder.relative_to(raw_dir).as_posix()
        if "lmdb" in folder.name:
            skips.append(Skip(name, "lmdb_folder", "an lmdb collection (skipped by the official scripts)"))
            continue
        try:
            recorded = datetime.strptime(folder.name, DATE_FORMAT)
        except ValueError:
            skips.append(
                Skip(
                    name,
                    "undated_folder",
                    "holds raw/ but is not named YYYY-MM-DD_HH-MM-SS, the date the camera latency rule "
                    "needs; rename it to its recording date",
                )
            )
            continue
        for trajectory in (folder / "raw").glob("traj_group*/traj*"):
            if trajectory.is_dir():
                name = trajectory.relative_to(raw_dir).as_posix()
                sources.append(TrajectorySource(trajectory, name, recorded < LATENCY_FIXED_ON))
    sources.sort(key=lambda source: natural_key(source.name))
    skips.sort(key=lambda skip: natural_key(skip.name))
    return sources, skips


# --- Reading one trajectory -------------------------------------------------------------------------

# What the pickles of the raw release need: numpy arrays, dtypes and scalars (numpy 1 and 2 module
# names), builtin containers and numbers, and _codecs.encode (bytes in protocol-2 pickles).
_NUMPY_CORE = ("numpy.core", "numpy._core")
_ALLOWED_GLOBALS = frozenset(
    {("builtins", name) for name in ("dict", "list", "tuple", "set", "frozenset", "complex", "bytearray")}
    | {("collections", "OrderedDict"), ("_codecs", "encode"), ("numpy", "ndarray"), ("numpy", "dtype")}
    | {(f"{core}.multiarray", name) for core in _NUMPY_CORE for name in ("_reconstruct", "scalar")}
    | {(f"{core}.numeric", "_frombuffer") for core in _NUMPY_CORE}
)


class UnsafePickleError(pickle.UnpicklingError):
    """A pickle refers to a class or function outside the allowed numpy and builtin ones."""


class _RestrictedUnpickler(pickle.Unpickler):
    def find_class(self, module: str, name: str) -> Any:
        # Python 2 names (__builtin__, ...) as pickle's own fix_imports maps them.
        mapped = _compat_pickle.NAME_MAPPING.get((module, name))
        module, name = mapped if mapped else (_compat_pickle.IMPORT_MAPPING.get(module, module), name)
        if (module, name) not in _ALLOWED_GLOBALS:
            raise UnsafePickleError(f"{module}.{name}")
        return super().find_class(module, name)


def load_pickle(path: Path) -> Any:
    """Unpickles `path` allowing only numpy arrays, numbers, strings and builtin containers.

    Raises:
        TrajectorySkipped: kind "unsafe_pickle" when it holds anything else (nothing of it is imported or
            run), "bad_pickle" when it does not unpickle.
    """
    try:
        with open(path, "rb") as file:
            # latin1: the documented way to read numpy arrays pickled by Python 2.
            return _RestrictedUnpickler(file, encoding="latin1").load()
    except UnsafePickleError as err:
        raise TrajectorySkipped(
            "unsafe_pickle",
            f"{path.name} holds a {err} object; only numpy arrays, numbers, strings, lists and dicts are read",
        ) from None
    except Exception as err:  # noqa: BLE001 - a corrupt pickle raises many kinds; all mean "unreadable"
        raise TrajectorySkipped(
            "bad_pickle", f"{path.name} does not unpickle ({type(err).__name__}: {err})"
        ) from None


def _pose_rows(value: Any, what: str, rows: int | None = None) -> np.ndarray:
    try:
        array = np.asarray(value, dtype=np.float32)
    except (TypeError, ValueError) as err:
        raise TrajectorySkipped("bad_pickle", f"{what} is not numeric ({err})") from None
    if array.ndim != 2 or array.shape[1] != POSE_DIM:
        raise TrajectorySkipped("bad_pickle", f"{what} has shape {array.shape}, expected (N, {POSE_DIM})")
    if not np.isfinite(array).all():
        raise TrajectorySkipped("bad_pickle", f"{what} holds NaN or infinite values")
    return array


def read_full_state(obs_dict: Any) -> np.ndarray:
    """obs_dict.pkl's `full_state` as (T, 7) float32."""
    if not isinstance(obs_dict, dict) or "full_state" not in obs_dict:
        keys = sorted(map(str, obs_dict)) if isinstance(obs_dict, dict) else type(obs_dict).__name__
        raise TrajectorySkipped("bad_pickle", f"obs_dict.pkl has no full_state (found {keys})")
    return _pose_rows(obs_dict["full_state"], "obs_dict.pkl full_state")


def read_actions(policy_out: Any) -> np.ndarray:
    """policy_out.pkl's actions (a list of dicts with "actions", or of arrays) as (T-1, 7) float32."""
    if not isinstance(policy_out, (list, tuple)):
        raise TrajectorySkipped(
            "bad_pickle", f"policy_out.pkl holds a {type(policy_out).__name__}, not a list"
        )
    if not policy_out:
        return np.zeros((0, POSE_DIM), dtype=np.float32)
    if any(isinstance(step, dict) and "actions" not in step for step in policy_out):
        raise TrajectorySkipped("bad_pickle", "a policy_out.pkl step is a dict without actions")
    steps = [step["actions"] if isinstance(step, dict) else step for step in policy_out]
    try:
        rows = np.stack([np.asarray(step, dtype=np.float32).reshape(-1) for step in steps])
    except (TypeError, ValueError) as err:
        raise TrajectorySkipped(
            "bad_pickle", f"policy_out.pkl actions are not {POSE_DIM} numbers each ({err})"
        ) from None
    return _pose_rows(rows, "policy_out.pkl actions")


def read_instruction(path: Path) -> tuple[str, list[str]]:
    """The instruction of lang.txt at `path` and all its instruction lines; ("", []) without the file."""
    if not path.is_file():
        return "", []
    lines = [line.strip() for line in path.read_text(encoding="utf-8", errors="replace").splitlines()]
    instructions = [line for line in lines if line and "confidence" not in line]
    return (instructions[0] if instructions else ""), instructions


def frame_files(folder: Path, camera: str) -> list[Path]:
    """`<camera>/im_<t>.jpg` for t = 0..T-1.

    Raises:
        TrajectorySkipped: The camera folder is missing, empty, or has gaps.
    """
    camera_dir = folder / camera
    if not camera_dir.is_dir():
        cameras = sorted(p.name for p in folder.glob("images*") if p.is_dir())
        raise TrajectorySkipped("missing_file", f"no {camera}/ (cameras: {cameras or 'none'}); see --camera")
    indices = sorted(
        int(match.group(1)) for p in camera_dir.iterdir() if (match := re.fullmatch(r"im_(\d+)\.jpg", p.name))
    )
    if not indices:
        raise TrajectorySkipped("empty", f"{camera}/ holds no im_<t>.jpg")
    missing = sorted(set(range(indices[-1] + 1)) - set(indices))
    if missing:
        raise TrajectorySkipped(
            "missing_file", f"{camera}/im_{missing[0]}.jpg is missing ({len(missing)} gaps)"
        )
    return [camera_dir / f"im_{t}.jpg" for t in indices]


def align(
    observations: Sequence[Any], states: np.ndarray, actions: np.ndarray, latency_shift: bool
) -> tuple[Sequence[Any], np.ndarray, np.ndarray]:
    """Frames as the TFDS builder aligns them: observation t with action t, a zero action at the end.

    Takes T observations and states and T-1 actions; returns T frames, or T-1 with `latency_shift`
    (data before 2021-07-23: the first observation and the last action are dropped).
    """
    if latency_shift:
        observations, states, actions = observations[1:], states[1:], actions[:-1]
    return observations, states, np.concatenate([actions, np.zeros((1, POSE_DIM), dtype=actions.dtype)])


def read_image(path: Path, image_size: int | None) -> np.ndarray:
    """The RGB frame at `path` as (H, W, 3) uint8, squashed to (S, S) with Lanczos when `image_size` is S."""
    where = f"{path.parent.name}/{path.name}"
    try:
        with Image.open(path) as image:
            image.load()
            if image.mode != "RGB":
                raise TrajectorySkipped("bad_image", f"{where} is {image.mode}, not RGB")
            if image_size is not None and image.size != (image_size, image_size):
                image = image.resize((image_size, image_size), Image.Resampling.LANCZOS)
            return np.asarray(image, dtype=np.uint8)
    except TrajectorySkipped:
        raise
    except Exception as err:  # noqa: BLE001 - PIL raises many kinds; all mean "does not decode"
        raise TrajectorySkipped(
            "bad_image", f"{where} does not decode ({type(err).__name__}: {err})"
        ) from None


@dataclass(frozen=True)
class ReadSettings:
    """How frames are read; shared by the main process and the workers."""

    camera: str = DEFAULT_CAMERA
    image_size: int | None = None  # None: native size


@dataclass
class Trajectory:
    """One aligned trajectory: frame t is observation t and the action taken from it."""

    source: TrajectorySource
    images: np.ndarray  # (T, H, W, 3) uint8
    states: np.ndarray  # (T, 7) float32
    actions: np.ndarray  # (T, 7) float32, the last one zero
    instruction: str
    instructions: list[str]

    @property
    def num_frames(self) -> int:
        return len(self.actions)


def read_trajectory(source: TrajectorySource, settings: ReadSettings) -> Trajectory:
    """Reads, checks and aligns one trajectory.

    Raises:
        TrajectorySkipped: The trajectory cannot be converted (the reason says why).
    """
    folder = source.path
    for required in ("obs_dict.pkl", "policy_out.pkl"):
        if not (folder / required).is_file():
            raise TrajectorySkipped("missing_file", f"no {required}")
    frames = frame_files(folder, settings.camera)
    states = read_full_state(load_pickle(folder / "obs_dict.pkl"))
    actions = read_actions(load_pickle(folder / "policy_out.pkl"))
    if not (len(states) == len(frames) == len(actions) + 1):
        raise TrajectorySkipped(
            "count_mismatch",
            f"{len(frames)} {settings.camera} frames, {len(states)} full_state rows and {len(actions)} actions; "
            "expected T, T and T-1",
        )
    frames, states, actions = align(frames, states, actions, source.latency_shift)
    if len(frames) < 2:
        raise TrajectorySkipped("empty", f"{len(frames)} frame(s) after alignment, at least 2 are needed")
    images = [read_image(path, settings.image_size) for path in frames]
    if len({image.shape for image in images}) > 1:
        raise TrajectorySkipped("image_size", f"frames of several sizes {sorted({i.shape for i in images})}")
    instruction, instructions = read_instruction(folder / "lang.txt")
    return Trajectory(source, np.stack(images), states, actions, instruction, instructions)


@dataclass
class ReadResult:
    """A read trajectory, or why it was skipped."""

    source: TrajectorySource
    trajectory: Trajectory | None = None
    skip: Skip | None = None


def read_or_skip(source: TrajectorySource, settings: ReadSettings) -> ReadResult:
    try:
        return ReadResult(source, trajectory=read_trajectory(source, settings))
    except TrajectorySkipped as err:
        return ReadResult(source, skip=Skip(source.name, err.kind, err.reason))
    except Exception as err:  # noqa: BLE001 - e.g. an unreadable file: a bad trajectory never stops the run
        return ReadResult(source, skip=Skip(source.name, "read_error", f"{type(err).__name__}: {err}"))


def _start_worker() -> None:
    """Pool initializer: the main process handles Ctrl-C and SIGTERM (and stops the pool)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def read_trajectories(
    sources: list[TrajectorySource], settings: ReadSettings, workers: int
) -> Iterator[ReadResult]:
    """`read_or_skip` of `sources`, in order, by `workers` processes (0: in this process).

    At most two trajectories per worker are under way or waiting, which bounds memory. Close the
    iterator (e.g. `contextlib.closing`) to stop the workers early (the reads under way finish first).

    Raises:
        BridgeError: A worker process died (killed, out of memory).
    """
    if workers == 0:
        for source in sources:
            yield read_or_skip(source, settings)
        return
    # fork: workers only decode JPEGs and read pickles, and start before the dataset's writer threads.
    methods = multiprocessing.get_all_start_methods()
    context = multiprocessing.get_context("fork" if "fork" in methods else "spawn")
    pool = ProcessPoolExecutor(workers, mp_context=context, initializer=_start_worker)
    try:
        queued = iter(sources)
        pending = deque(
            (source, pool.submit(read_or_skip, source, settings))
            for source in itertools.islice(queued, 2 * workers)
        )
        while pending:
            source, future = pending.popleft()
            try:
                result = future.result()
                for queued_source in itertools.islice(queued, 1):
                    pending.append((queued_source, pool.submit(read_or_skip, queued_source, settings)))
            except BrokenProcessPool as err:
                raise BridgeError(
                    f"A reader process died (killed, or out of memory?) while reading {source.name} or the "
                    "trajectories after it; every episode written so far is kept. Rerun the same command to "
                    "continue, with --workers 0 to read in the main process."
                ) from err
            yield result
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


# --- Writing the dataset ----------------------------------------------------------------------------


def bridge_features(image_shape: tuple[int, int, int], encode_videos: bool = False) -> dict[str, dict]:
    """The dataset features, with `observation.image` of (H, W, 3) `image_shape`."""
    return {
        OBS_IMAGE: {
            "dtype": "video" if encode_videos else "image",
            "shape": tuple(image_shape),
            "names": ["height", "width", "channels"],
        },
        OBS_STATE: {"dtype": "float32", "shape": (POSE_DIM,), "names": POSE_NAMES},
        ACTION: {"dtype": "float32", "shape": (POSE_DIM,), "names": POSE_NAMES},
        POSE_IS_PAD: {"dtype": "bool", "shape": (1,), "names": None},
    }


@dataclass
class ConvertConfig:
    """A conversion run; see `lerobot_pad.cli.convert_bridge` for what each field means."""

    raw_dir: str | Path
    root: str | Path | None = None
    repo_id: str = DEFAULT_REPO_ID
    camera: str = DEFAULT_CAMERA
    image_size: int | None = None
    video_only: bool = False
    encode_videos: bool = False
    workers: int = 2
    max_trajectories: int | None = None
    progress: bool = True

    @property
    def dataset_root(self) -> Path:
        return Path(self.root) if self.root is not None else HF_LEROBOT_HOME / self.repo_id

    @property
    def settings(self) -> dict[str, Any]:
        """What bridge_conversion.json records, and a rerun must repeat."""
        return {
            "camera": self.camera,
            "image_size": self.image_size,
            "video_only": self.video_only,
            "encode_videos": self.encode_videos,
        }

    def validate(self) -> None:
        """Raises BridgeError naming the bad value."""
        if not re.fullmatch(r"images\d+", self.camera):
            raise BridgeError(
                f"--camera must name an RGB camera folder (images0, images1, ...), got {self.camera!r}."
            )
        if self.image_size is not None and not 8 <= self.image_size <= 4096:
            raise BridgeError(f"--image_size must be between 8 and 4096, got {self.image_size}.")
        if self.workers < 0:
            raise BridgeError(f"--workers must be 0 (read in this process) or more, got {self.workers}.")
        if self.max_trajectories is not None and self.max_trajectories < 1:
            raise BridgeError(f"--max_trajectories must be at least 1, got {self.max_trajectories}.")


@dataclass
class ConversionSummary:
    """What a conversion run did."""

    root: Path
    found: int = 0
    existing_episodes: int = 0
    to_convert: int = 0
    episodes_saved: int = 0
    frames_saved: int = 0
    skips: list[Skip] = field(default_factory=list)
    seconds: float = 0.0
    interrupted: bool = False
    skipped_file: Path | None = None

    def report(self, max_listed: int = 50) -> str:
        """A human-readable account: episodes, speed, the skipped trajectories and what to do next."""
        rate = self.frames_saved / self.seconds if self.seconds > 0 else 0.0
        lines = [
            (
                f"{'Interrupted' if self.interrupted else 'Done'}: {self.episodes_saved} episodes "
                f"({self.frames_saved} frames) written to {self.root} in {self.seconds:.1f} s "
                f"({rate:.1f} frames/s); {self.existing_episodes} were there before, {self.found} "
                f"trajectories found, {self.to_convert} to convert."
            )
        ]
        if self.skips:
            kinds = Counter(skip.kind for skip in self.skips)
            lines.append(
                f"Skipped {len(self.skips)}: " + ", ".join(f"{n} {kind}" for kind, n in sorted(kinds.items()))
            )
            lines += [f"  {skip.name}: {skip.reason}" for skip in self.skips[:max_listed]]
            if len(self.skips) > max_listed:
                lines.append(f"  ... and {len(self.skips) - max_listed} more")
            if self.skipped_file is not None:
                lines.append(f"The list with reasons: {self.skipped_file}")
        if self.interrupted:
            lines.append("Run the same command again to convert the rest.")
        return "\n".join(lines)


def _read_jsonl(path: Path) -> list[dict[str, Any]]:
    if not path.is_file():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def _write_jsonl(path: Path, rows: list[dict[str, Any]]) -> None:
    write_text(path, "".join(json.dumps(row) + "\n" for row in rows))


class _BridgeWriter:
    """The dataset being written: opened or created (at the first trajectory), one whole episode at a time."""

    def __init__(self, config: ConvertConfig):
        self.config = config
        self.root = config.dataset_root
        self.dataset: LeRobotDataset | None = None
        self.image_shape: tuple[int, int, int] | None = None
        self.written: set[str] = set()
        self.created = False
        self.appending = False  # the dataset is open to append episodes (created or resumed)
        self.root_existed = self.root.exists()
        self._open_existing()

    def _open_existing(self) -> None:
        """Opens the dataset at `root` to append to, after checking it was written with these settings.

        Raises:
            DatasetMismatchError: `root` holds something else, a dataset with other features or settings,
                or one that does not load.
        """
        root = self.root
        info = existing_info(root, DatasetMismatchError)
        if info is None:
            return
        if info["total_episodes"] == 0:  # left by a killed run before its first episode
            shutil.rmtree(root)
            return
        found_settings = (
            json.loads((root / SETTINGS_FILE).read_text()) if (root / SETTINGS_FILE).is_file() else None
        )
        if found_settings is None:
            raise DatasetMismatchError(
                f"{root} holds a LeRobot dataset this converter did not write (no {SETTINGS_FILE}); nothing was "
                "written. Pick another --root."
            )
        if found_settings != self.config.settings:
            raise DatasetMismatchError(
                f"{root} was converted with {found_settings}, this run asks for {self.config.settings}; nothing "
                "was written. Rerun with the options it was converted with, or pick another --root."
            )
        shape = tuple(info["features"].get(OBS_IMAGE, {}).get("shape", ()))
        expected = feature_signature(bridge_features(shape, self.config.encode_videos))  # type: ignore[arg-type]
        found = feature_signature(info["features"])
        if expected != found or info["fps"] != FPS:
            raise DatasetMismatchError(
                f"{root} holds a dataset with other features or fps ({found}, fps {info['fps']}); nothing was "
                "written. Pick another --root."
            )
        dataset = open_local(
            self.config.repo_id, root, DatasetMismatchError,
            "probably left by a run killed with SIGKILL or out of disk; nothing was written. Move it away or "
            "pick another --root.",
        )
        sources = _read_jsonl(root / SOURCES_FILE)
        if len(sources) < dataset.num_episodes:
            raise DatasetMismatchError(
                f"{root / SOURCES_FILE} lists {len(sources)} trajectories but the dataset holds "
                f"{dataset.num_episodes} episodes, so this run cannot tell which are converted; nothing was "
                "written. Pick another --root."
            )
        if len(sources) > dataset.num_episodes:  # episodes lost by a killed run: convert them again
            sources = sources[: dataset.num_episodes]
            _write_jsonl(root / SOURCES_FILE, sources)
        self.dataset = dataset
        self.image_shape = shape  # type: ignore[assignment]
        self.written = {row["path"] for row in sources}

    @property
    def num_episodes(self) -> int:
        return self.dataset.num_episodes if self.dataset is not None else 0

    def _ensure_dataset(self, image_shape: tuple[int, int, int]) -> LeRobotDataset:
        if self.dataset is None:
            if self.root.exists():  # empty
                shutil.rmtree(self.root)
            self.dataset = LeRobotDataset.create(
                self.config.repo_id,
                fps=FPS,
                features=bridge_features(image_shape, self.config.encode_videos),
                root=self.root,
                robot_type=ROBOT_TYPE,
                use_videos=self.config.encode_videos,
                image_writer_threads=IMAGE_WRITER_THREADS,
            )
            (self.root / SETTINGS_FILE).write_text(json.dumps(self.config.settings, indent=2) + "\n")
            self.image_shape = image_shape
            self.created = True
        elif not self.created and not self.appending:  # opened to read what it holds: reopen to append
            self.dataset = resume_dataset(self.config.repo_id, self.root, IMAGE_WRITER_THREADS)
            self.appending = True
        return self.dataset

    def check(self, trajectory: Trajectory) -> None:
        """Raises TrajectorySkipped when `trajectory`'s frames do not fit the dataset."""
        shape = trajectory.images.shape[1:]
        if self.image_shape is not None and shape != self.image_shape:
            raise TrajectorySkipped(
                "image_size",
                f"frames of {shape[1]}x{shape[0]}, the dataset's are {self.image_shape[1]}x{self.image_shape[0]}; "
                "convert with --image_size S to squash every trajectory to SxS",
            )

    def write(self, trajectory: Trajectory) -> None:
        """Writes `trajectory` as the next episode and records its source; all or nothing."""
        dataset = self._ensure_dataset(trajectory.images.shape[1:])  # type: ignore[arg-type]
        video_only = self.config.video_only
        zeros = np.zeros(POSE_DIM, dtype=np.float32)
        pose_is_pad = np.array([video_only], dtype=bool)
        episode_index = dataset.num_episodes
        try:
            for t in range(trajectory.num_frames):
                dataset.add_frame(
                    {
                        OBS_IMAGE: trajectory.images[t],
                        OBS_STATE: zeros if video_only else trajectory.states[t],
                        ACTION: zeros if video_only else trajectory.actions[t],
                        POSE_IS_PAD: pose_is_pad,
                        "task": trajectory.instruction,
                    }
                )
            save_episode(dataset)
        except BaseException:
            if dataset.num_episodes == episode_index:  # not saved: drop the buffered frames and images
                dataset.clear_episode_buffer()
            raise
        row = {
            "episode_index": episode_index,
            "path": trajectory.source.name,
            "frames": trajectory.num_frames,
            "latency_shift": trajectory.source.latency_shift,
            "instruction": trajectory.instruction,
            "instructions": trajectory.instructions,
        }
        with open(self.root / SOURCES_FILE, "a") as file:
            file.write(json.dumps(row) + "\n")
            file.flush()
            os.fsync(file.fileno())
        self.written.add(trajectory.source.name)

    def close(self, skips: list[Skip]) -> Path | None:
        """Finishes the dataset and writes the skip list; removes a dataset this run created empty.

        Returns the skip list's path (None when no dataset is left).
        """
        if self.dataset is not None:
            finish_dataset(self.dataset)
            # Saved episodes' frames live in the parquet files (images) or videos; what is left is temporary.
            shutil.rmtree(self.root / "images", ignore_errors=True)
        if self.created and self.dataset is not None and self.dataset.num_episodes == 0:
            shutil.rmtree(self.root, ignore_errors=True)
            if self.root_existed:
                self.root.mkdir()
            return None
        if self.dataset is None:
            return None
        path = self.root / SKIPPED_FILE
        _write_jsonl(path, [{"path": s.name, "kind": s.kind, "reason": s.reason} for s in skips])
        return path


def convert(config: ConvertConfig) -> ConversionSummary:
    """Converts the trajectories under `config.raw_dir` not yet in the dataset at `config.dataset_root`.

    Checks the settings and an existing dataset before writing anything. Bad trajectories are skipped
    and listed in the summary (and meta/bridge_skipped.jsonl). An interrupt (SIGINT, SIGTERM) stops the
    run after the episode being written; the dataset then holds every complete episode and loads, and
    the summary says `interrupted`. Any other error propagates after the same cleanup. A run that saves
    no episode into a new dataset leaves no dataset behind.

    Raises:
        BridgeError: A setting is out of range, --raw_dir is not a folder, or the output folder holds
            something this run must not append to.
    """
    config.validate()
    sources, folder_skips = find_trajectories(config.raw_dir)
    if config.max_trajectories is not None:
        sources = sources[: config.max_trajectories]
    writer = _BridgeWriter(config)
    todo = [source for source in sources if source.name not in writer.written]
    summary = ConversionSummary(
        root=writer.root,
        found=len(sources),
        existing_episodes=writer.num_episodes,
        to_convert=len(todo),
        skips=list(folder_skips),
    )
    settings = ReadSettings(config.camera, config.image_size)
    workers = min(config.workers, len(todo))
    logger.info(
        f"Converting {len(todo)} trajectories into {writer.root} with {workers or 'no'} worker processes."
    )
    start = time.perf_counter()
    bar = tqdm(total=len(todo), desc="trajectories", unit="traj", disable=not config.progress)
    with InterruptGuard() as guard:
        try:
            with closing(read_trajectories(todo, settings, workers)) as results:
                for result in results:
                    try:
                        if result.skip is not None:
                            raise TrajectorySkipped(result.skip.kind, result.skip.reason)
                        assert result.trajectory is not None
                        writer.check(result.trajectory)
                        with guard.deferred():  # an interrupt is raised once the episode is counted
                            writer.write(result.trajectory)
                            summary.episodes_saved += 1
                            summary.frames_saved += result.trajectory.num_frames
                    except TrajectorySkipped as err:
                        summary.skips.append(Skip(result.source.name, err.kind, err.reason))
                    bar.update(1)
                    bar.set_postfix(saved=summary.episodes_saved, skipped=len(summary.skips), refresh=False)
        except KeyboardInterrupt:
            summary.interrupted = True
        finally:
            bar.close()
            with guard.deferred():
                summary.skipped_file = writer.close(summary.skips)
            summary.seconds = time.perf_counter() - start
    return summary
