"""The Meta-World pose-target controller: PAD's "simple linear interpolation motion planner".

With `pose_target="state"` PAD predicts future `observation.state` values (Meta-World: hand xyz in metres
and the gripper opening obs[3], absolute). Only the first predicted pose is executed: this executor steps
the hand toward it along a straight line and asks `PadPolicy.select_action` for a new prediction once the
target is reached or its step budget is spent.

Meta-World (metaworld 3.0.0, `SawyerXYZEnv`) in its own units:
    - action[:3] in [-1, 1] moves the mocap target by `action * action_scale` (1 cm per unit per step);
      the hand follows the mocap through a weld constraint, lagging it by about 2 cm at 6 mm per step;
    - action[3] drives the two finger actuators with (+a, -a): +1 closes, -1 opens;
    - obs[3] is the distance between the claws / 0.1 m, clipped to [0, 1]: 1.0 fully open, about 0.29
      when closed on nothing (measured), larger when closed on an object.

Semantics (the authors' released Meta-World evaluation, Robert-gyj/Prediction_with_Action; re-written
here, not copied), per env of the batch:
    - motion: action[:3] = unit vector toward the target xyz x speed; speed 0.6 (6 mm per step), 0.3
      closer than 3 cm;
    - the target is reached when the hand is closer than 5 mm, or lower than z = 0.05 m (the table
      height the mocap cannot pass); it is checked after every executed step;
    - gripper while moving: close with effort 0.7 when both the target opening and the current opening
      are below 0.75, otherwise open with -1 (so a grasp waits until the hand is at the target);
    - a "grasp moment" is a plan whose target opening differs from the opening at plan time by more than
      0.2; when such a plan reaches its xyz target with a target opening below 0.82, the hand stops and
      the gripper closes (effort 0.7) for 19 more steps;
    - at most 50 env steps per target (motion and grasp together), then a new prediction;
    - at most 20 predictions per episode (None: unlimited); afterwards the env is held still (zero motion,
      last gripper command) until `reset()`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from lerobot_pad.configuration_pad import PadConfig
from lerobot_pad.control.executors import RobotUnits, register_executor
from lerobot_pad.diffusion import PadPrediction

# Per-env phases.
MOVING, GRASPING, NEEDS_PLAN, FINISHED = 0, 1, 2, 3


@dataclass(frozen=True)
class LinearPlanner:
    """The pure part of the controller: (hand pose, target pose) -> one Meta-World action, batched.

    Poses are (B, 4) arrays: hand xyz in metres and the gripper opening (obs[3]); actions are (B, 4) in the
    env's units ([-1, 1], gripper +1 closes). Defaults: the authors' values.
    """

    speed: float = 0.6
    slow_speed: float = 0.3
    slow_radius: float = 0.03
    tolerance: float = 0.005
    floor_z: float = 0.05  # a hand lower than this counts as arrived (the mocap cannot go lower)
    close_effort: float = 0.7
    open_effort: float = -1.0
    close_below: float = 0.75  # close while moving only if target and current openings are below this
    grasp_change: float = 0.2  # a plan changing the opening by more than this is a grasp moment
    grasp_below: float = 0.82  # ... which closes in place at the target if the target opening is below this
    grasp_steps: int = 19

    def distance(self, pose: np.ndarray, target: np.ndarray) -> np.ndarray:
        return np.linalg.norm(np.asarray(target)[..., :3] - np.asarray(pose)[..., :3], axis=-1)

    def reached(self, pose: np.ndarray, target: np.ndarray) -> np.ndarray:
        """(B,) bool: the hand is within `tolerance` of the target xyz, or at the floor."""
        return (self.distance(pose, target) < self.tolerance) | (np.asarray(pose)[..., 2] < self.floor_z)

    def is_grasp_moment(self, pose: np.ndarray, target: np.ndarray) -> np.ndarray:
        """(B,) bool, decided once per plan from the opening at plan time."""
        return np.abs(np.asarray(target)[..., 3] - np.asarray(pose)[..., 3]) > self.grasp_change

    def motion_action(self, pose: np.ndarray, target: np.ndarray) -> np.ndarray:
        """(B, 4): move toward the target xyz at constant speed; gripper by the opening rule."""
        pose, target = np.asarray(pose, dtype=np.float64), np.asarray(target, dtype=np.float64)
        delta = target[..., :3] - pose[..., :3]
        dist = np.linalg.norm(delta, axis=-1, keepdims=True)
        speed = np.where(dist > self.slow_radius, self.speed, self.slow_speed)
        xyz = delta / np.maximum(dist, 1e-9) * speed  # a zero distance gives a zero motion
        close = (target[..., 3] < self.close_below) & (pose[..., 3] < self.close_below)
        grip = np.where(close, self.close_effort, self.open_effort)
        return np.clip(np.concatenate([xyz, grip[..., None]], axis=-1), -1.0, 1.0)

    def grasp_action(self, pose: np.ndarray) -> np.ndarray:
        """(B, 4): stay, close the gripper."""
        action = np.zeros(np.shape(pose)[:-1] + (4,))
        action[..., 3] = self.close_effort
        return action


class PoseController:
    """Executor following the first predicted future state of each env (see the module docstring).

    Each env of the batch has its own target, phase and step budget; `needs_plan` is True as soon as one
    env needs a new target, and `set_plan` then only replaces the targets of the envs that asked. The
    bookkeeping is kept in numpy (robot units, float64), so it works in and out of `torch.inference_mode`.

    Args:
        units: maps between the policy's normalised space and robot units (LeRobot's normalisation with
            the policy's statistics); the default identity: poses, predictions and actions are already in
            robot units.
        planner: the motion rule (default: the authors' values).
        max_steps_per_target: env steps per predicted target before replanning (the authors: 50).
        max_replans: predictions per episode, then the hand is held still (the authors: 20; None:
            unlimited).
    """

    def __init__(
        self,
        units: RobotUnits | None = None,
        planner: LinearPlanner | None = None,
        max_steps_per_target: int = 50,
        max_replans: int | None = 20,
    ):
        if max_steps_per_target < 1 or (max_replans is not None and max_replans < 1):
            raise ValueError(
                f"controller_max_steps_per_target ({max_steps_per_target}) and controller_max_replans "
                f"({max_replans}) must be >= 1 (controller_max_replans may be None: unlimited)."
            )
        self.units = units or RobotUnits()
        self.planner = planner or LinearPlanner()
        self.max_steps = max_steps_per_target
        self.max_plans = max_replans
        self.action_dim = 4  # of the env it drives; checked at execution (training needs no controller)
        self.reset()

    @classmethod
    def from_config(cls, config: PadConfig, units: RobotUnits) -> PoseController:
        """The controller of `--policy.executor=pose_controller`, with the config's `controller_*` values."""
        planner = LinearPlanner(
            speed=config.controller_speed,
            slow_speed=config.controller_slow_speed,
            slow_radius=config.controller_slow_radius,
            tolerance=config.controller_tolerance,
        )
        controller = cls(units, planner, config.controller_max_steps_per_target, config.controller_max_replans)
        controller.action_dim = config.action_dim
        return controller

    # --- Executor protocol ---------------------------------------------------------------------------
    def reset(self) -> None:
        self.phase: np.ndarray | None = None  # (B,) int: MOVING, GRASPING, NEEDS_PLAN or FINISHED
        self.target: np.ndarray | None = None  # (B, 4) robot units
        self.steps: np.ndarray | None = None  # (B,) env steps since the plan
        self.grasp_count: np.ndarray | None = None  # (B,) grasp steps done
        self.grasp_moment: np.ndarray | None = None  # (B,) bool
        self.plans: np.ndarray | None = None  # (B,) predictions received this episode
        self.last_grip: np.ndarray | None = None  # (B,) last gripper command

    def needs_plan(self, pose: Tensor) -> bool:
        self._update(self._robot_pose(pose))
        return bool((self.phase == NEEDS_PLAN).any())

    def set_plan(self, prediction: PadPrediction, pose: Tensor) -> None:
        pose = self._robot_pose(pose)
        self._update(pose)
        target = _numpy(self.units.unnormalize_state(prediction.poses[:, 0]))[:, :4]
        new = self.phase == NEEDS_PLAN
        self.target[new] = target[new]
        self.steps[new] = 0
        self.grasp_count[new] = 0
        self.grasp_moment[new] = self.planner.is_grasp_moment(pose, target)[new]
        self.plans[new] += 1
        self.phase[new] = MOVING

    def next_action(self, pose: Tensor) -> Tensor:
        state = pose
        pose = self._robot_pose(pose)
        self._update(pose)
        moving, grasping = self.phase == MOVING, self.phase == GRASPING
        action = np.zeros((pose.shape[0], 4))
        action[:, 3] = self.last_grip  # envs without a plan hold still
        action[moving] = self.planner.motion_action(pose[moving], self.target[moving])
        action[grasping] = self.planner.grasp_action(pose[grasping])
        self.steps[moving | grasping] += 1
        self.grasp_count[grasping] += 1
        self.last_grip = action[:, 3].copy()
        return self.units.normalize_action(torch.as_tensor(action, dtype=state.dtype, device=state.device))

    # --- internals -----------------------------------------------------------------------------------
    def _robot_pose(self, pose: Tensor) -> np.ndarray:
        """(B, 4) normalised state -> hand xyz + opening in robot units."""
        if pose.ndim != 2 or pose.shape[-1] != 4 or self.action_dim != 4:
            raise ValueError(
                "executor='pose_controller' drives Meta-World: it needs a 4-d observation.state (hand xyz "
                f"+ gripper opening) and a 4-d action, got a state of shape {tuple(pose.shape)} and a "
                f"{self.action_dim}-d action."
            )
        return _numpy(self.units.unnormalize_state(pose))

    def _update(self, pose: np.ndarray) -> None:
        """Advances each env's phase from the latest observation (idempotent for one observation)."""
        b = pose.shape[0]
        if self.phase is None or self.phase.shape[0] != b:
            self.phase = np.full(b, NEEDS_PLAN)
            self.target = pose.copy()
            self.steps = np.zeros(b, dtype=np.int64)
            self.grasp_count = np.zeros(b, dtype=np.int64)
            self.grasp_moment = np.zeros(b, dtype=bool)
            self.plans = np.zeros(b, dtype=np.int64)
            self.last_grip = np.full(b, self.planner.open_effort)
        p = self.planner
        # The target is checked after each executed step (never before the first one).
        hit = (self.phase == MOVING) & (self.steps > 0) & p.reached(pose, self.target)
        grasp = hit & self.grasp_moment & (self.target[:, 3] < p.grasp_below)
        self.phase[grasp] = GRASPING
        self.phase[hit & ~grasp] = NEEDS_PLAN
        self.phase[(self.phase == GRASPING) & (self.grasp_count >= p.grasp_steps)] = NEEDS_PLAN
        active = (self.phase == MOVING) | (self.phase == GRASPING)
        self.phase[active & (self.steps >= self.max_steps)] = NEEDS_PLAN
        if self.max_plans is not None:
            self.phase[(self.phase == NEEDS_PLAN) & (self.plans >= self.max_plans)] = FINISHED


def _numpy(x: Tensor) -> np.ndarray:
    return x.detach().to("cpu", torch.float64).numpy()


register_executor("pose_controller", PoseController.from_config)
