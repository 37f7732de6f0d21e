"""The Meta-World pose-target controller: the pure planner, the executor's state machine, and closed loops
in the real Meta-World env (metaworld 3.0.0 through LeRobot's wrapper)."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("HF_HUB_OFFLINE", "1")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402
from lerobot.configs.types import FeatureType, PolicyFeature  # noqa: E402

from lerobot_pad import PadConfig  # noqa: E402
from lerobot_pad.control.executors import EXECUTOR_FACTORIES, RobotUnits, make_executor  # noqa: E402
from lerobot_pad.control.pose_controller import (  # noqa: E402
    FINISHED,
    GRASPING,
    MOVING,
    LinearPlanner,
    PoseController,
)
from lerobot_pad.diffusion import PadPrediction  # noqa: E402

TASK = "reach-v3"


def pad_config(**overrides) -> PadConfig:
    kwargs = dict(
        input_features={
            "observation.image": PolicyFeature(FeatureType.VISUAL, (3, 32, 32)),
            "observation.state": PolicyFeature(FeatureType.STATE, (4,)),
        },
        output_features={"action": PolicyFeature(FeatureType.ACTION, (4,))},
        device="cpu",
        pose_target="state",
        executor="pose_controller",
        num_inference_steps=2,
    )
    kwargs.update(overrides)
    return PadConfig(**kwargs)


def prediction(targets) -> PadPrediction:
    """A fake PAD prediction whose first future state is `targets` (B, 4); two more futures follow."""
    t = torch.as_tensor(np.asarray(targets), dtype=torch.float32).reshape(-1, 1, 4)
    return PadPrediction(poses=t.repeat(1, 3, 1), image_latents=torch.zeros(t.shape[0], 3, 1, 1, 1))


def obs(state) -> torch.Tensor:
    """The current pose (B, 4) executors are given."""
    return torch.as_tensor(np.asarray(state), dtype=torch.float32).reshape(-1, 4)


# --- the pure planner ---------------------------------------------------------------------------------
def test_planner_speeds_direction_and_gripper_rule():
    p = LinearPlanner()
    pose = np.array([[0.0, 0.6, 0.2, 1.0], [0.0, 0.6, 0.2, 1.0], [0.0, 0.6, 0.2, 0.3], [0.0, 0.6, 0.2, 0.3]])
    target = np.array(
        [
            [0.1, 0.6, 0.2, 1.0],  # 10 cm along +x, stay open
            [0.0, 0.58, 0.2, 0.3],  # 2 cm along -y, close wanted but the gripper is open: keep it open
            [0.0, 0.6, 0.1, 0.3],  # 10 cm down, closed and staying closed: keep closing
            [0.0, 0.6, 0.2, 0.3],  # already there: no motion
        ]
    )
    a = p.motion_action(pose, target)
    expected = [[0.6, 0, 0, -1.0], [0, -0.3, 0, -1.0], [0, 0, -0.6, 0.7], [0, 0, 0, 0.7]]
    np.testing.assert_allclose(a, expected, atol=1e-12)
    # Diagonal motion keeps the speed as the norm of the xyz action.
    a = p.motion_action(np.array([[0.0, 0.6, 0.2, 1.0]]), np.array([[0.1, 0.7, 0.3, 1.0]]))
    assert np.linalg.norm(a[0, :3]) == pytest.approx(0.6, abs=1e-12)
    assert np.abs(a).max() <= 1.0


def test_planner_reached_and_grasp_moment():
    p = LinearPlanner()
    target = np.array([[0.0, 0.6, 0.2, 1.0]] * 3)
    pose = np.array([[0.004, 0.6, 0.2, 1.0], [0.006, 0.6, 0.2, 1.0], [0.1, 0.6, 0.049, 1.0]])
    assert p.reached(pose, target).tolist() == [True, False, True]  # the last one is at the floor
    opening = np.array([[0, 0, 0, 1.0], [0, 0, 0, 0.85], [0, 0, 0, 0.3]])
    closed = np.array([[0, 0, 0, 0.3]] * 3)
    assert p.is_grasp_moment(opening, closed).tolist() == [True, True, False]
    np.testing.assert_array_equal(p.grasp_action(pose[:1]), [[0.0, 0.0, 0.0, 0.7]])


# --- the executor state machine, on an ideal point-mass hand ------------------------------------------
class PointHand:
    """The hand moves exactly action * 1 cm per step (no mocap lag); the gripper moves 0.1 per step."""

    def __init__(self, states):
        self.state = np.array(states, dtype=np.float64).reshape(-1, 4)

    def step(self, action: torch.Tensor) -> None:
        a = action.numpy().astype(np.float64)
        self.state[:, :3] += a[:, :3] * 0.01
        self.state[:, 3] = np.clip(self.state[:, 3] - 0.1 * np.sign(a[:, 3]), 0.3, 1.0)


def test_registered_and_built_from_config():
    assert EXECUTOR_FACTORIES["pose_controller"] == PoseController.from_config
    cfg = pad_config(controller_speed=0.5, controller_tolerance=0.01, controller_max_steps_per_target=7)
    ex = make_executor(cfg)
    assert isinstance(ex, PoseController)
    p = ex.planner
    assert (p.speed, p.slow_speed, p.tolerance, ex.max_steps) == (0.5, 0.3, 0.01, 7)
    defaults = PoseController.from_config(pad_config(), RobotUnits())
    p = defaults.planner
    assert (p.speed, p.slow_speed, p.slow_radius, p.tolerance) == (0.6, 0.3, 0.03, 0.005)
    assert (defaults.max_steps, defaults.max_plans) == (50, None)  # the default: replans as often as needed
    assert PoseController.from_config(pad_config(controller_max_replans=20), RobotUnits()).max_plans == 20
    assert pad_config(executor=None).executor == "pose_controller"  # the executor that fits state targets
    # Training needs no controller: a 3-d action is refused when the controller is asked to act.
    three = make_executor(pad_config(output_features={"action": PolicyFeature(FeatureType.ACTION, (3,))}))
    with pytest.raises(ValueError, match="4-d"):
        three.needs_plan(obs([0.0, 0.6, 0.2, 1.0]))


def test_state_targets_are_never_executed_as_actions():
    """Bug: pose_target=state with the action queue sent predicted states to the env as actions."""
    with pytest.raises(ValueError, match="not actions.*executor=pose_controller"):
        pad_config(executor="action_queue")
    with pytest.raises(ValueError, match="needs pose_target='state'"):
        pad_config(pose_target="action")  # executor="pose_controller" given above
    assert pad_config(pose_target="action", executor=None).executor == "action_queue"


def test_needs_plan_lifecycle_reach_budget_and_reset():
    ex = PoseController()
    hand = PointHand([0.0, 0.6, 0.2, 1.0])
    assert ex.needs_plan(obs(hand.state))  # nothing planned yet
    ex.set_plan(prediction([[0.052, 0.6, 0.2, 1.0]]), obs(hand.state))
    steps = 0
    while not ex.needs_plan(obs(hand.state)):
        assert ex.phase[0] == MOVING
        hand.step(ex.next_action(obs(hand.state)))
        steps += 1
        assert steps <= 50
    # 52 -> 28 mm at 6 mm/step (4 steps), then 3 mm/step until within 5 mm: 28 -> 4 mm (8 steps).
    assert steps == 12
    assert np.linalg.norm(hand.state[0, :3] - [0.052, 0.6, 0.2]) == pytest.approx(0.004, abs=1e-5)
    assert ex.needs_plan(obs(hand.state))  # stays True until a new plan comes (idempotent)

    # An unreachable target: the budget of 50 steps is spent, then a new plan is asked for.
    ex.set_plan(prediction([[0.05, 0.6, 0.2, 1.0]]), obs(hand.state))
    stuck = hand.state.copy() + [[0.2, 0.0, 0.0, 0.0]]  # the hand never moves
    n = 0
    while not ex.needs_plan(obs(stuck)):
        ex.next_action(obs(stuck))
        n += 1
    assert n == 50

    ex.set_plan(prediction([[0.2, 0.6, 0.2, 1.0]]), obs(hand.state))
    assert not ex.needs_plan(obs(hand.state))
    ex.reset()
    assert ex.needs_plan(obs(hand.state))


def test_grasp_moment_closes_in_place_for_19_steps():
    ex = PoseController()
    hand = PointHand([0.0, 0.6, 0.2, 1.0])
    ex.needs_plan(obs(hand.state))
    ex.set_plan(prediction([[0.0, 0.6, 0.17, 0.3]]), obs(hand.state))  # 3 cm down, then close
    actions = []
    while not ex.needs_plan(obs(hand.state)):
        a = ex.next_action(obs(hand.state))
        actions.append(a[0].clone())
        hand.step(a)
    actions = torch.stack(actions)
    moving = actions[:, :3].abs().sum(-1) > 0
    n_move = int(moving.sum())
    assert moving[:n_move].all() and (actions[:n_move, 3] == -1.0).all()  # approach with the gripper open
    assert len(actions) - n_move == 19  # then stay and close
    torch.testing.assert_close(actions[n_move:], torch.tensor([0.0, 0.0, 0.0, 0.7]).expand(19, 4))
    assert hand.state[0, 3] == pytest.approx(0.3)


def test_batched_envs_have_their_own_targets():
    ex = PoseController()
    hand = PointHand([[0.0, 0.6, 0.2, 1.0], [0.0, 0.6, 0.2, 1.0]])
    assert ex.needs_plan(obs(hand.state))
    ex.set_plan(prediction([[0.01, 0.6, 0.2, 1.0], [0.0, 0.7, 0.2, 1.0]]), obs(hand.state))
    while not ex.needs_plan(obs(hand.state)):
        hand.step(ex.next_action(obs(hand.state)))
    assert ex.phase.tolist() == [2, MOVING]  # env 0 reached its near target, env 1 is still on its way
    far_target, far_steps = ex.target[1].copy(), ex.steps[1]
    ex.set_plan(prediction([[0.0, 0.6, 0.25, 1.0], [-0.5, -0.5, -0.5, 0.0]]), obs(hand.state))
    np.testing.assert_array_equal(ex.target[1], far_target)  # env 1 keeps its target and its step count
    assert ex.steps[1] == far_steps and ex.steps[0] == 0
    assert ex.plans.tolist() == [2, 1]
    np.testing.assert_allclose(ex.target[0], [0.0, 0.6, 0.25, 1.0], atol=1e-7)


def test_replan_budget_then_hold_still():
    ex = PoseController(max_replans=2)
    hand = PointHand([0.0, 0.6, 0.2, 1.0])
    for i in range(2):
        assert ex.needs_plan(obs(hand.state))
        ex.set_plan(prediction([[0.0, 0.6 + 0.01 * (i + 1), 0.2, 0.3]]), obs(hand.state))
        while not ex.needs_plan(obs(hand.state)) and ex.phase[0] != FINISHED:
            hand.step(ex.next_action(obs(hand.state)))
    assert not ex.needs_plan(obs(hand.state)) and ex.phase[0] == FINISHED
    a = ex.next_action(obs(hand.state))
    torch.testing.assert_close(a, torch.tensor([[0.0, 0.0, 0.0, 0.7]]))  # still, keeps the grasp
    ex.reset()
    assert ex.needs_plan(obs(hand.state))


def test_works_in_robot_units_through_the_units_it_is_given():
    scale, shift = torch.tensor([2.0, 3.0, 4.0, 0.5]), torch.tensor([0.1, -0.2, 0.3, 0.0])
    ex = PoseController(RobotUnits(unnormalize_state=lambda x: x * scale + shift, normalize_action=lambda a: a * 10))
    to_norm = lambda s: (torch.as_tensor(s, dtype=torch.float32) - shift) / scale  # noqa: E731
    current, target = [0.0, 0.6, 0.2, 1.0], [0.1, 0.6, 0.2, 1.0]
    o = to_norm(current)[None]
    ex.needs_plan(o)
    ex.set_plan(prediction(to_norm(target)[None]), o)
    np.testing.assert_allclose(ex.target[0], target, atol=1e-6)
    torch.testing.assert_close(ex.next_action(o)[0], torch.tensor([6.0, 0.0, 0.0, -10.0]), atol=1e-5, rtol=0)


def test_state_survives_inference_mode_boundaries():
    """lerobot-eval calls select_action under torch.inference_mode; other callers may not."""
    ex = PoseController()
    o = obs([0.0, 0.6, 0.2, 1.0])
    with torch.inference_mode():
        assert ex.needs_plan(o)
        ex.set_plan(prediction([[0.1, 0.6, 0.2, 1.0]]), o)
        ex.next_action(o)
    assert not ex.needs_plan(o)
    torch.testing.assert_close(ex.next_action(o), torch.tensor([[0.6, 0.0, 0.0, -1.0]]))
    assert ex.steps.tolist() == [2]


# --- the real Meta-World env ----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def metaworld_env():
    from lerobot_pad.compat import MetaworldEnv, metaworld_base_env

    env = MetaworldEnv(task=TASK, obs_type="pixels_agent_pos")
    yield metaworld_base_env(env)  # the metaworld 3.0.0 env LeRobot wraps; stepping it directly skips the 480x480 renders
    env.close()


def run_to_target(env, ex: PoseController, target) -> tuple[int, np.ndarray]:
    """Closed loop on one target: steps taken until the controller asks for a new plan, final state."""
    state = env._get_obs()[:4]
    assert ex.needs_plan(obs(state))
    ex.set_plan(prediction([target]), obs(state))
    steps = 0
    while not ex.needs_plan(obs(state)):
        state = env.step(ex.next_action(obs(state))[0].numpy())[0][:4]
        steps += 1
    return steps, state


@pytest.mark.parametrize("offset", [(0.05, 0.0, 0.0), (0.0, -0.04, -0.03), (-0.08, 0.05, 0.02)])
def test_real_env_reaches_target_within_tolerance_and_budget(metaworld_env, offset):
    env = metaworld_env
    env.reset(seed=0)
    ex = PoseController()
    start = env._get_obs()[:4]
    target = start.copy()
    target[:3] += offset
    steps, state = run_to_target(env, ex, target)
    error = np.linalg.norm(state[:3] - target[:3])
    print(f"offset {offset}: {steps} steps, error {error * 1000:.1f} mm")
    assert error < 0.005
    assert steps < 50
    assert ex.plans.item() == 1


def test_real_env_gripper_closes_and_opens(metaworld_env):
    env = metaworld_env
    env.reset(seed=0)
    ex = PoseController()
    start = env._get_obs()[:4]
    assert start[3] > 0.95  # Meta-World resets with the gripper open (obs[3] = claw distance / 0.1 m)
    close = start.copy()
    close[2] -= 0.03
    close[3] = 0.3
    steps, state = run_to_target(env, ex, close)
    assert ex.phase[0] != GRASPING and steps > 19  # approached, then closed in place for 19 steps
    assert state[3] < 0.5, state
    # Opening happens while moving toward a target whose opening is above 0.75.
    opened = state.copy()
    opened[1] += 0.08
    opened[3] = 1.0
    for _ in range(3):
        steps, state = run_to_target(env, ex, opened)
        if state[3] > 0.95:
            break
    assert state[3] > 0.95, state
    assert np.linalg.norm(state[:3] - opened[:3]) < 0.005


@pytest.fixture(scope="module")
def pad_policy():
    from lerobot_pad import PadPolicy

    stats = {
        "observation.state": {
            "min": torch.tensor([-0.3, 0.4, 0.05, 0.0]),
            "max": torch.tensor([0.3, 0.9, 0.35, 1.0]),
            "mean": torch.zeros(4),
            "std": torch.ones(4),
        },
        # Not symmetric: the round trip through normalize_action and LeRobot's unnormaliser must be exact.
        "action": {
            "min": torch.tensor([-0.7, -1.0, -0.4, -1.0]),
            "max": torch.tensor([1.0, 0.8, 1.0, 1.0]),
            "mean": torch.zeros(4),
            "std": torch.ones(4),
        },
    }
    cfg = pad_config(depth=1, hidden_size=32, num_heads=2)
    policy = PadPolicy(cfg, dataset_stats=stats)
    return policy, stats


def test_pad_policy_select_action_with_its_own_denoiser(pad_policy):
    policy, _ = pad_policy
    assert isinstance(policy.executor, PoseController)
    g = torch.Generator().manual_seed(0)
    batch = {
        "observation.image": torch.rand(2, 3, 32, 32, generator=g),
        "observation.state": torch.rand(2, 4, generator=g) * 2 - 1,
        "task": ["reach the goal", "reach the goal"],
    }
    policy.reset()
    with torch.inference_mode():
        actions = [policy.select_action(batch) for _ in range(3)]
    assert all(a.shape == (2, 4) and torch.isfinite(a).all() for a in actions)
    assert policy.last_prediction.poses.shape == (2, 3, 4)
    assert (policy.executor.plans >= 1).all()


def test_policy_end_to_end_in_lerobot_vector_env(pad_policy, monkeypatch):
    """PadPolicy (executor="pose_controller") driven by lerobot-eval's loop: LeRobot's vector env, its
    observation preprocessing, PAD's pre/post processors; the denoiser is replaced by fixed targets."""
    from lerobot.envs.factory import make_env

    from lerobot_pad import make_pad_pre_post_processors
    from lerobot_pad.compat import MetaworldEnvConfig, policy_observation

    policy, stats = pad_policy
    cfg = policy.config
    pre, post = make_pad_pre_post_processors(cfg, dataset_stats=stats)

    envs = make_env(MetaworldEnvConfig(task=TASK), n_envs=2)
    venv = next(iter(next(iter(envs.values())).values()))
    try:
        observation, _ = venv.reset(seed=[0, 1])
        start = policy_observation(venv, observation)["observation.state"].numpy()
        offsets = np.array([[0.04, 0.0, 0.0], [0.0, 0.03, 0.02]], dtype=np.float32)
        targets = start.copy()
        targets[:, :3] += offsets
        calls = []

        def fake_predict(batch, num_inference_steps=None):
            calls.append(batch["observation.state"].clone())
            norm = pre({"observation.state": torch.from_numpy(targets), "task": ""})["observation.state"]
            return prediction(norm)  # the targets normalised by LeRobot's own preprocessor

        monkeypatch.setattr(policy, "predict", fake_predict)
        policy.reset()
        actions = []
        for _ in range(40):
            batch = pre(policy_observation(venv, observation))
            actions.append(post(policy.select_action(batch)).clone())
            if len(calls) == 2:  # the first env to reach its target asked for a new prediction
                break
            observation, *_ = venv.step(actions[-1].numpy())
        assert len(calls) == 2, "no env reached its target within 40 steps"
        # The first actions, back in env units: 0.6 toward the target, the gripper open.
        direction = offsets / np.linalg.norm(offsets, axis=1, keepdims=True)
        expected = np.concatenate([0.6 * direction, -np.ones((2, 1), np.float32)], axis=1)
        np.testing.assert_allclose(actions[0].numpy(), expected, atol=1e-5)
        # The replan was asked for from an observation within 5 mm of that env's target.
        replanned = policy.executor.plans == 2
        state = policy_observation(venv, observation)["observation.state"].numpy()
        errors = np.linalg.norm(state[:, :3] - targets[:, :3], axis=1)
        print(f"{len(actions) - 1} steps to the first target; errors (mm) {np.round(errors * 1000, 1)}")
        assert replanned.any() and (errors[replanned] < 0.005).all(), errors
        # The normalised state the policy saw is the env's state in the policy's space.
        seen = policy.unnormalize_state(calls[-1]).numpy()
        np.testing.assert_allclose(seen, state, atol=1e-5)
    finally:
        venv.close()


def test_unit_conversions_are_built_once_and_follow_new_statistics(make_policy, monkeypatch):
    """The controller converts units at every env step: LeRobot's normaliser step is built once, and
    again only when the statistics change (fine-tuning sets new ones, a checkpoint loads its own)."""
    from lerobot_pad import modeling_pad

    policy = make_policy(pose_target="state", executor="pose_controller")
    built = []
    real = modeling_pad.normalizer_step
    monkeypatch.setattr(modeling_pad, "normalizer_step", lambda *a, **k: built.append(a[2]) or real(*a, **k))
    state = torch.full((2, policy.config.state_dim), 0.25)
    first = policy.unnormalize_state(state)
    for _ in range(5):
        torch.testing.assert_close(policy.unnormalize_state(state), first)
    assert built == ["observation.state"]  # one step for six conversions
    stats = {k: v * 2 for k, v in policy.state_stats.as_dict().items()}
    policy.state_stats.set(stats)
    assert not torch.allclose(policy.unnormalize_state(state), first)  # the new statistics are used
    assert built == ["observation.state"] * 2
