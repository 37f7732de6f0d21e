"""Reading the BridgeData-v2 raw release: finding its trajectories and reading each as the official
scripts read it (frames, states, actions, alignment, instruction), more strictly checked.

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
"""

from __future__ import annotations

import _compat_pickle
import itertools
import logging
import multiprocessing
import os
import pickle
import re
import signal
from collections import deque
from collections.abc import Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

FPS = 5
ROBOT_TYPE = "widowx"
DEFAULT_REPO_ID = "local/bridge_data_v2"
DEFAULT_CAMERA = "images0"
POSE_NAMES = ["x", "y", "z", "roll", "pitch", "yaw", "gripper"]
POSE_DIM = len(POSE_NAMES)
LATENCY_FIXED_ON = datetime(2021, 7, 23)  # data recorded before this date has one step of camera latency
DATE_FORMAT = "%Y-%m-%d_%H-%M-%S"

logger = logging.getLogger(__name__)


class BridgeError(RuntimeError):
    """A problem with the converter's input or output folder, with a message that says how to fix it."""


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
