"""What a Meta-World recording is made of, as plain values (no simulator, no LeRobot: the CLIs' --help
reads them): LeRobot's env camera size, the depth range recorded, the instruction sources, the
collector's default repo id."""

from __future__ import annotations

from typing import Literal

ENV_IMAGE_SIZE: int = 480  # LeRobot's Meta-World env renders its camera at 480x480

# Recorded depth: the distance along the camera's axis, mapped linearly from [DEPTH_NEAR, DEPTH_FAR] metres
# to [0, 1] (clipped).
DEPTH_NEAR: float = 0.4
DEPTH_FAR: float = 2.0

InstructionSource = Literal["env", "paper"]
INSTRUCTION_SOURCES: tuple[str, ...] = ("env", "paper")

DEFAULT_REPO_ID = "local/metaworld_mt50_pad"
