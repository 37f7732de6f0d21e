"""Pieces of the dataset tools' settings dataclasses, which their console scripts parse with LeRobot's draccus
(`lerobot.configs.parser.wrap`), so that a field IS a flag: the output dataset (`--dataset.root`,
`--dataset.repo_id`, as LeRobot names them) and yes/no fields written either way (`--depth` or
`--depth=false`). Plain Python: the scripts' --help reads them without importing LeRobot."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any


@dataclasses.dataclass
class OutputDataset:
    """The LeRobotDataset a tool writes (LeRobot's --dataset.* names). A tool whose repo id has a default
    subclasses it with that default (draccus builds a nested dataclass from the flags given, not from the
    field's default)."""

    # Repository id recorded in the dataset.
    repo_id: str
    # Dataset folder (default: $HF_LEROBOT_HOME/<repo_id>).
    root: Path | None = None

    def __post_init__(self) -> None:
        if self.root is not None:
            self.root = Path(self.root)

    @property
    def folder(self) -> Path:
        """`root`, or LeRobot's default $HF_LEROBOT_HOME/<repo_id>."""
        if self.root is not None:
            return self.root
        from lerobot.utils.constants import HF_LEROBOT_HOME  # here: the scripts' --help does not import LeRobot

        return HF_LEROBOT_HOME / self.repo_id


def switch(default: bool = False) -> Any:
    """A bool dataclass field that draccus also takes without a value: `--flag` means `--flag=true`
    (`--flag=false`, `--flag=no`, ... as LeRobot's bool flags)."""
    return dataclasses.field(default=default, metadata={"custom_args": {"nargs": "?", "const": "true"}})
