"""The one place that knows which LeRobot this runs on: 0.4.4 (Python 3.10-3.11) or 0.5-0.7 (Python 3.12+).

LeRobot moved some names between the two lines. Each is resolved here, from its new module first and its
old one second, on first use (several import a simulator or a large package), so the rest of the package
imports them from this module and from LeRobot's public paths, and never asks which LeRobot it runs on.

    from lerobot_pad.compat import dataset_to_policy_features, load_info
"""

from __future__ import annotations

import contextlib
import importlib
import importlib.util
import inspect
import json
from collections.abc import Iterator
from importlib.metadata import version
from importlib.resources import files
from typing import Any

from packaging.version import Version

from lerobot_pad.thread_priority import scheduling_policy_kept

LEROBOT_VERSION: Version = Version(version("lerobot"))
"""The installed LeRobot's version."""

# name -> (module, attribute) places, the newest line's first.
_PLACES: dict[str, tuple[tuple[str, str], ...]] = {
    "dataset_to_policy_features": (
        ("lerobot.utils.feature_utils", "dataset_to_policy_features"),
        ("lerobot.datasets.utils", "dataset_to_policy_features"),
    ),
    "_load_info": (("lerobot.datasets.io_utils", "load_info"), ("lerobot.datasets.utils", "load_info")),
    "load_nested_dataset": (
        ("lerobot.datasets.io_utils", "load_nested_dataset"),
        ("lerobot.datasets.utils", "load_nested_dataset"),
    ),
    "DEFAULT_FEATURES": (("lerobot.utils.constants", "DEFAULT_FEATURES"), ("lerobot.datasets.utils", "DEFAULT_FEATURES")),
    "ImageTransforms": (("lerobot.transforms", "ImageTransforms"), ("lerobot.datasets.transforms", "ImageTransforms")),
    "ImageTransformsConfig": (
        ("lerobot.transforms", "ImageTransformsConfig"),
        ("lerobot.datasets.transforms", "ImageTransformsConfig"),
    ),
    # lerobot-eval's Meta-World config (`--env.type=metaworld`).
    "MetaworldEnvConfig": (("lerobot.envs.configs", "MetaworldEnvConfig"), ("lerobot.envs.configs", "MetaworldEnv")),
    # The gymnasium env it builds; importing it imports metaworld and mujoco (set MUJOCO_GL first).
    "MetaworldEnv": (
        ("lerobot.sim.integrations.metaworld", "MetaworldEnv"),
        ("lerobot.envs.metaworld", "MetaworldEnv"),
    ),
    # What lerobot-record (0.4.4) and lerobot-rollout (0.5+) run at every robot step with a policy.
    "predict_action": (("lerobot.common.control_utils", "predict_action"),
                       ("lerobot.utils.control_utils", "predict_action")),
    "METAWORLD_TASK_DESCRIPTIONS": (
        ("lerobot.sim.integrations.metaworld", "TASK_DESCRIPTIONS"),
        ("lerobot.envs.metaworld", "TASK_DESCRIPTIONS"),
    ),
}
_SIMULATOR_NAMES = {"MetaworldEnv", "METAWORLD_TASK_DESCRIPTIONS"}
_resolved: dict[str, Any] = {}

# The packages holding LeRobot's Meta-World task table (`metaworld_config.json`), the newest line's first.
_METAWORLD_CONFIG_PACKAGES = ("lerobot.sim.integrations", "lerobot.envs")

__all__ = ["LEROBOT_VERSION", "load_info", "metaworld_base_env", "metaworld_config", "policy_observation", "rollout",
           "resume_dataset", "finish_dataset", *(name for name in _PLACES if not name.startswith("_"))]


def _module_exists(name: str) -> bool:
    try:
        return importlib.util.find_spec(name) is not None
    except ModuleNotFoundError:  # a parent package is missing
        return False


def _resolve(name: str) -> Any:
    for module_name, attribute in _PLACES[name]:
        if not _module_exists(module_name):
            continue
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as error:
            if name in _SIMULATOR_NAMES and error.name in ("metaworld", "mujoco"):
                raise ModuleNotFoundError(
                    f"Meta-World is not installed ({error.name} is missing): "
                    "pip install 'lerobot_policy_pad[metaworld]'."
                ) from error
            raise
        if hasattr(module, attribute):
            return getattr(module, attribute)
    places = ", ".join(f"{module}.{attribute}" for module, attribute in _PLACES[name])
    raise ImportError(
        f"LeRobot {LEROBOT_VERSION} has no {name} (looked in {places}); lerobot_policy_pad supports "
        "LeRobot >=0.4.4,<0.8: pip install 'lerobot>=0.4.4,<0.8'."
    )


def __getattr__(name: str) -> Any:
    if name not in _PLACES:
        raise AttributeError(f"module 'lerobot_pad.compat' has no attribute {name!r}")
    if name not in _resolved:
        _resolved[name] = _resolve(name)
    return _resolved[name]


def load_info(root: Any) -> dict[str, Any]:
    """The `meta/info.json` of the local dataset at `root`, as a dict (0.5+ reads it as a DatasetInfo,
    whose dict-style access is deprecated)."""
    info = __getattr__("_load_info")(root)
    return info.to_dict() if hasattr(info, "to_dict") else info


def metaworld_base_env(env: Any) -> Any:
    """The metaworld 3.0.0 env inside LeRobot's `MetaworldEnv` `env`, built now if LeRobot defers it
    (0.5+ builds it on the first reset, inside the worker process)."""
    ensure = getattr(env, "_ensure_env", None)
    if ensure is not None:
        ensure()
    return env._env


def metaworld_config() -> dict[str, Any]:
    """LeRobot's Meta-World task table (`metaworld_config.json`: task names and ids, difficulty groups,
    descriptions, expert policies), read as a file: importing the env module would import mujoco."""
    for package in _METAWORLD_CONFIG_PACKAGES:
        if _module_exists(package):
            table = files(package).joinpath("metaworld_config.json")
            if table.is_file():
                return json.loads(table.read_text())
    raise ImportError(
        f"LeRobot {LEROBOT_VERSION} ships no metaworld_config.json (looked in {', '.join(_METAWORLD_CONFIG_PACKAGES)})."
    )


def rollout(*, max_episode_steps: int | None = None, **kwargs: Any) -> dict:
    """lerobot-eval's own `rollout(**kwargs)` of one batch of episodes, cut after `max_episode_steps`
    steps when given (0.5+ takes it as an argument; on 0.4.4 the sub-envs' limit is lowered meanwhile)."""
    from lerobot.scripts.lerobot_eval import rollout as lerobot_rollout

    if max_episode_steps is None or "max_episode_steps" in inspect.signature(lerobot_rollout).parameters:
        if max_episode_steps is not None:
            kwargs["max_episode_steps"] = max_episode_steps
        return lerobot_rollout(**kwargs)
    envs = kwargs["env"].envs
    limits = [env._max_episode_steps for env in envs]
    for env, limit in zip(envs, limits, strict=True):
        env._max_episode_steps = min(limit, max_episode_steps)
    try:
        return lerobot_rollout(**kwargs)
    finally:
        for env, limit in zip(envs, limits, strict=True):
            env._max_episode_steps = limit


def policy_observation(env: Any, observation: dict[str, Any]) -> dict[str, Any]:
    """What lerobot-eval hands the processors for `observation` of vector env `env`: LeRobot's keys
    (`observation.image`, `observation.state`), float (B, C, H, W) images in [0, 1], the "task" strings."""
    from lerobot.envs import utils

    if env.metadata.get("canonical_observations", False):  # 0.5+: the env already uses LeRobot's keys
        batch = utils.prepare_canonical_observation(observation)
    else:
        batch = utils.preprocess_observation(observation)
    batch["task"] = list(env.call("task_description"))
    return batch


def resume_dataset(repo_id: str, root: Any, image_writer_threads: int) -> Any:
    """The local LeRobotDataset at `root` opened to append episodes, its images written by
    `image_writer_threads` threads (0.5+: `LeRobotDataset.resume`; 0.4.4: the dataset plus its image writer)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    if hasattr(LeRobotDataset, "resume"):
        return LeRobotDataset.resume(repo_id, root=root, image_writer_threads=image_writer_threads)
    dataset = LeRobotDataset(repo_id, root=root)
    dataset.start_image_writer(num_processes=0, num_threads=image_writer_threads)
    return dataset


def finish_dataset(dataset: Any) -> None:
    """Waits for `dataset`'s pending image writes, stops its writer threads and closes its files (and
    encodes the videos still pending, keeping this thread's scheduling policy: lerobot_pad.thread_priority)."""
    with scheduling_policy_kept():
        if getattr(dataset, "image_writer", None) is not None:  # 0.4.4; 0.5+ stops them in finalize()
            dataset.stop_image_writer()
        dataset.finalize()


# Every LeRobot attribute this package replaces at run time, by what needs it: its places as (module,
# attribute path), the newest line's first; a patch replaces every place the installed LeRobot has, and
# needs one. `patched` is the one way the package replaces one; tests/test_patch_points.py checks every
# entry on each supported line, so a LeRobot that moves a name fails there, not in a user's run.
PATCH_POINTS: dict[str, tuple[tuple[str, str], ...]] = {
    # lerobot-pad-eval --image_size: lerobot_eval's converters of the env's observations (0.5+ has both,
    # the second for sim envs that give LeRobot's keys themselves; 0.4.4 the first)
    "eval_camera_size": (("lerobot.scripts.lerobot_eval", "preprocess_observation"),
                         ("lerobot.scripts.lerobot_eval", "prepare_canonical_observation")),
    # lerobot-pad-eval / -collect-metaworld --scene: the render scene set before the env's first render
    "metaworld_scene": (("lerobot.sim.integrations.metaworld", "MetaworldEnv.reset"),
                        ("lerobot.envs.metaworld", "MetaworldEnv.reset")),
}


def patch_targets(point: str) -> list[tuple[Any, str]]:
    """(object, attribute name) of each place of PATCH_POINTS[point] the installed LeRobot has.

    Raises:
        AttributeError: it has none of them (LeRobot moved the name: update PATCH_POINTS and the patch).
    """
    found = []
    for module, path in PATCH_POINTS[point]:
        if not _module_exists(module):
            continue
        owner: Any = importlib.import_module(module)
        *parents, name = path.split(".")
        for parent in parents:
            owner = getattr(owner, parent, None)
        if owner is not None and hasattr(owner, name):
            found.append((owner, name))
    if not found:
        places = ", ".join(f"{m}.{p}" for m, p in PATCH_POINTS[point])
        raise AttributeError(f"LeRobot {LEROBOT_VERSION} has none of {places}, which lerobot-pad patches "
                             f"({point}): install the LeRobot version in pyproject.toml.")
    return found


@contextlib.contextmanager
def patched(point: str, wrap: Any) -> Iterator[None]:
    """While open, every place of PATCH_POINTS[point] holds `wrap(original)`; restored on exit, also after an
    error."""
    targets = patch_targets(point)
    originals = [getattr(owner, name) for owner, name in targets]
    for (owner, name), original in zip(targets, originals, strict=True):
        setattr(owner, name, wrap(original))
    try:
        yield
    finally:
        for (owner, name), original in zip(targets, originals, strict=True):
            setattr(owner, name, original)
