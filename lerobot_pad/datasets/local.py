"""Local LeRobotDatasets our writers read or append to: their feature signature, and opening one with
the local cause of a failure (LeRobot falls back to the Hub when local files do not load, and its error
then hides why)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from lerobot.datasets.lerobot_dataset import LeRobotDataset

from lerobot_pad.compat import DEFAULT_FEATURES


def feature_signature(features: dict[str, dict[str, Any]]) -> dict[str, tuple]:
    """{key: (dtype, shape, names)} of the features a writer chose (LeRobot's own index columns left out)."""
    return {
        key: (ft["dtype"], tuple(ft["shape"]), ft.get("names"))
        for key, ft in features.items()
        if key not in DEFAULT_FEATURES
    }


def open_local(repo_id: str, root: Path, error: type[Exception], advice: str, **kwargs: Any) -> LeRobotDataset:
    """LeRobotDataset(repo_id, root=root, **kwargs), or `error` naming the local cause and `advice`."""
    try:
        return LeRobotDataset(repo_id, root=root, **kwargs)
    except Exception as err:
        cause: BaseException = err
        while cause.__context__ is not None:  # the Hub fallback's error hides the local one
            cause = cause.__context__
        raise error(
            f"The LeRobot dataset at {root} does not load ({type(cause).__name__}: {cause}); {advice}"
        ) from err
