"""Executors: how one PAD prediction becomes a stream of env actions.

`PadPolicy.select_action` asks its executor for an action every env step and hands it a new prediction
whenever the executor says it needs one. Executors see tensors only: the current pose (B, state_dim)
that the policy reads from the observation, and predictions. All values are in the policy's normalised
space; LeRobot's postprocessor unnormalises the action afterwards. An executor that works in robot units
gets `RobotUnits`, the two maps it needs, from the policy.

    ActionQueueExecutor : predicted actions (pose_target="action"), replanning every n_action_steps
    (pose_controller)   : the Meta-World pose-target controller, registered by lerobot_pad.control
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

from torch import Tensor

from lerobot_pad.configuration_pad import PadConfig
from lerobot_pad.diffusion import PadPrediction


def _identity(x: Tensor) -> Tensor:
    return x


@dataclass(frozen=True)
class RobotUnits:
    """Maps between the policy's normalised space and robot units (LeRobot's normalisation)."""

    unnormalize_state: Callable[[Tensor], Tensor] = _identity  # (..., state_dim) normalised -> robot
    normalize_action: Callable[[Tensor], Tensor] = _identity  # (..., action_dim) robot -> normalised


class Executor(Protocol):
    def reset(self) -> None:
        """Forget the current plan (called at every env reset)."""

    def needs_plan(self, pose: Tensor) -> bool:
        """Whether `select_action` must run the denoiser before the next action; pose (B, state_dim)."""

    def set_plan(self, prediction: PadPrediction, pose: Tensor) -> None:
        """Take a fresh prediction made at the current pose."""

    def next_action(self, pose: Tensor) -> Tensor:
        """(B, action_dim), normalised."""


class ActionQueueExecutor:
    """Executes the first `n_action_steps` predicted actions, then asks for a new plan."""

    def __init__(self, n_action_steps: int = 1):
        self.n_action_steps = n_action_steps
        self._queue: deque[Tensor] = deque()

    @classmethod
    def from_config(cls, config: PadConfig, units: RobotUnits) -> ActionQueueExecutor:
        # PadConfig refuses executor="action_queue" with pose_target="state": it would act on states.
        return cls(config.n_action_steps)

    def reset(self) -> None:
        self._queue.clear()

    def needs_plan(self, pose: Tensor) -> bool:
        return not self._queue

    def set_plan(self, prediction: PadPrediction, pose: Tensor) -> None:
        self._queue.extend(prediction.poses[:, : self.n_action_steps].transpose(0, 1))  # n x (B, A)

    def next_action(self, pose: Tensor) -> Tensor:
        return self._queue.popleft()

    def queued(self) -> int:
        """Actions planned and not yet executed."""
        return len(self._queue)


# executor name -> factory(config, units)
EXECUTOR_FACTORIES: dict[str, Callable[[PadConfig, RobotUnits], Executor]] = {
    "action_queue": ActionQueueExecutor.from_config
}


def register_executor(name: str, factory: Callable[[PadConfig, RobotUnits], Executor]) -> None:
    """Makes `--policy.executor=<name>` build `factory(config, units)`."""
    EXECUTOR_FACTORIES[name] = factory


def make_executor(config: PadConfig, units: RobotUnits | None = None) -> Executor:
    if config.executor not in EXECUTOR_FACTORIES:
        raise NotImplementedError(
            f"executor {config.executor!r} is not available; known: {sorted(EXECUTOR_FACTORIES)}. "
            "The pose-target controller ships with the Meta-World support of lerobot_pad."
        )
    return EXECUTOR_FACTORIES[config.executor](config, units or RobotUnits())
