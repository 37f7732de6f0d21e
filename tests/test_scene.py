"""The env's scenes (lerobot_pad.metaworld.scene): demos recorded in one show the policy what
lerobot-pad-eval --scene shows it, the fast scene's pictures are not the default scene's, the recoloured
and moved-camera scenes change the pictures as declared and not the episodes (the same seed, the same
initial state and expert), and a scene is set before the env's first render or not at all."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
import pytest

from lerobot_pad.compat import MetaworldEnv, MetaworldEnvConfig, metaworld_base_env
from lerobot_pad.datasets.metaworld.recording import ExpertRecorder, RecordingSettings, episode_seed, resize_image
from lerobot_pad.metaworld.scene import SCENES, apply_scene, metaworld_scene

TASK, SIZE = "reach-v3", 48


def _first_frame_as_evaluated(scene: str, seed: int) -> np.ndarray:
    """The first camera frame of LeRobot's env under lerobot-pad-eval --scene, at the demos' size."""
    with metaworld_scene(scene):
        env = MetaworldEnv(task=TASK, **MetaworldEnvConfig(task=TASK).gym_kwargs)
        np.random.seed(seed)  # the initial state Meta-World draws (lerobot-pad-eval --paired_episodes)
        observation, _ = env.reset(seed=seed)
    env.close()
    return resize_image(observation["pixels"], SIZE)


def test_demos_of_the_fast_scene_show_what_its_evaluation_shows_and_differ_from_the_default():
    seed = episode_seed(0, TASK, slot=0, attempt=0)
    recorded = {}
    for scene in ("default", "fast"):
        recorder = ExpertRecorder(RecordingSettings(image_size=SIZE, max_episode_steps=2, keep_failures=True,
                                                    scene=scene))
        recorded[scene] = recorder.record_episode(TASK, seed).images[0]
        recorder.close()
        np.testing.assert_array_equal(recorded[scene], _first_frame_as_evaluated(scene, seed))
    difference = np.abs(recorded["fast"].astype(int) - recorded["default"].astype(int))
    assert difference.mean() > 1.0  # no shadows, no multisampling: another picture of the same state


def test_the_scene_is_set_before_the_first_render_and_checked():
    env = MetaworldEnv(task=TASK, **MetaworldEnvConfig(task=TASK).gym_kwargs)
    try:
        with pytest.raises(ValueError, match="unknown scene 'dark'"):
            apply_scene(env, "dark")
        env.reset(seed=0)  # renders its observation
        apply_scene(env, "default")  # the env's own scene: nothing to change
        with pytest.raises(RuntimeError, match="before the env's first render"):
            apply_scene(env, "fast")
        assert metaworld_base_env(env).model.vis.quality.offsamples == 4  # untouched
    finally:
        env.close()
    reset = MetaworldEnv.reset
    with metaworld_scene("fast"):
        assert MetaworldEnv.reset is not reset
    assert MetaworldEnv.reset is reset  # restored


def test_the_flags_are_checked(capsys):
    from lerobot_pad.cli.collect_metaworld import main as collect_main
    from lerobot_pad.cli.eval import main as eval_main

    with pytest.raises(SystemExit, match="--scene takes one of default, fast"):
        eval_main(["--scene=dark", "--env.type=metaworld"])
    with pytest.raises(SystemExit, match="async envs"):  # they would render the env's own scene
        eval_main(["--scene=fast", "--eval.use_async_envs=true", "--env.type=metaworld"])
    assert collect_main(["--tasks", TASK, "--scene", "dark"]) == 2
    assert f"--scene must be one of {SCENES}, got 'dark'" in capsys.readouterr().err
    assert {"fast_recolored", "fast_moved_camera"} <= set(SCENES)


def test_a_dataset_records_its_scene_and_is_not_appended_to_in_another(tmp_path):
    from lerobot_pad.datasets.metaworld import CollectConfig, CollectOutput, collect
    from lerobot_pad.datasets.metaworld.writer import CollectionError
    from lerobot_pad.metaworld.scene import recorded_scene

    def run(scene: str, episodes: int) -> CollectConfig:
        return CollectConfig(tasks=TASK, episodes_per_task=episodes, dataset=CollectOutput(root=tmp_path / "demos"),
                             workers=0, no_progress=True, image_size=SIZE, max_episode_steps=3, keep_failures=True,
                             scene=scene)

    assert collect(run("fast", 1)).episodes_saved == 1
    assert recorded_scene(tmp_path / "demos") == "fast"
    with pytest.raises(CollectionError, match="rendered in the fast scene; --scene default would mix"):
        collect(run("default", 2))
    assert collect(run("fast", 2)).episodes_saved == 1  # the same scene appends
    assert recorded_scene(tmp_path / "nothing") == "default"  # a dataset from before scenes were recorded


def test_a_mixture_takes_the_scene_its_sources_record_and_refuses_two(tmp_path):
    from lerobot_pad.metaworld.scene import common_scene, record_scene

    robot, video, bridge = (tmp_path / name for name in ("robot", "video", "bridge"))
    for root in (robot, video, bridge):
        (root / "meta").mkdir(parents=True)
    assert common_scene([robot, bridge]) is None  # no source records a scene: the mixture records none
    record_scene(robot, "fast")
    assert common_scene([robot, bridge]) == "fast"  # a dataset of real video records no scene
    record_scene(video, "default")
    with pytest.raises(ValueError, match="rendered in different scenes"):
        common_scene([robot, video, bridge])


def _recorded(scene: str, steps: int = 3):
    """The first `steps` steps of reach-v3's first demo (collector seed 0) recorded in `scene`."""
    recorder = ExpertRecorder(RecordingSettings(image_size=SIZE, max_episode_steps=steps, keep_failures=True,
                                                scene=scene))
    try:
        return recorder.record_episode(TASK, episode_seed(0, TASK, slot=0, attempt=0))
    finally:
        recorder.close()


def test_the_other_places_are_the_same_episodes_in_other_pictures():
    source = _recorded("fast")
    for scene in ("default", "fast_recolored", "fast_moved_camera"):
        target = _recorded(scene)
        np.testing.assert_array_equal(target.environment_states, source.environment_states)  # objects, goal, hand
        np.testing.assert_array_equal(target.actions, source.actions)  # the expert acts alike
        assert np.abs(target.images.astype(int) - source.images.astype(int)).mean() > 1.0
    seed = 7  # under lerobot-pad-eval --paired_episodes: NumPy's stream seeded alike, the same initial state
    states = []
    for scene in ("fast", "fast_recolored", "fast_moved_camera"):
        with metaworld_scene(scene):
            env = MetaworldEnv(task=TASK, **MetaworldEnvConfig(task=TASK).gym_kwargs)
            np.random.seed(seed)
            observation, _ = env.reset(seed=seed)
        states.append((observation["agent_pos"], metaworld_base_env(env)._get_obs()))
        env.close()
    for agent_pos, raw in states[1:]:
        np.testing.assert_array_equal(agent_pos, states[0][0])
        np.testing.assert_array_equal(raw, states[0][1])


def test_the_recolored_scene_tints_the_table_and_darkens_the_sky():
    source, target = (_recorded(scene, steps=1).images[0].astype(float) for scene in ("fast", "fast_recolored"))
    table = (slice(36, 48), slice(16, 40))  # the table top below the hand, in the bottom middle of the picture
    sky = (slice(0, 4), slice(20, 48))  # the background above the table, top right
    red, _, blue = source[table].mean(axis=(0, 1))
    assert red > blue + 20  # wood
    red, _, blue = target[table].mean(axis=(0, 1))
    assert blue > red + 10  # tinted blue
    assert target[sky].mean() < source[sky].mean() - 30
    assert target[sky][..., 2].mean() > target[sky][..., 0].mean()  # a dark blue


def _pixel(env: MetaworldEnv, point: np.ndarray) -> np.ndarray:
    """Where the env's camera (corner2) sees the world `point`, in pixels of a SIZE x SIZE frame."""
    base = metaworld_base_env(env)
    camera = base.mujoco_renderer.camera_id
    position, axes = base.data.cam_xpos[camera], base.data.cam_xmat[camera].reshape(3, 3)
    x, y, z = axes.T @ (point - position)  # the camera looks along its -z axis, y up
    focal = SIZE / 2 / np.tan(np.deg2rad(base.model.cam_fovy[camera]) / 2)
    return np.array([focal * x / -z, -focal * y / -z]) + SIZE / 2


def test_the_moved_camera_shows_the_same_things_from_the_side():
    from lerobot_pad.metaworld.scene import TABLE_TOP_CENTER

    pixels = {}
    for scene in ("fast", "fast_moved_camera"):
        with metaworld_scene(scene):
            env = MetaworldEnv(task=TASK, **MetaworldEnvConfig(task=TASK).gym_kwargs)
            env.reset(seed=0)
        corner = np.array([-0.7, 0.2, 0.0])  # the table top's front left corner
        pixels[scene] = _pixel(env, np.asarray(TABLE_TOP_CENTER)), _pixel(env, corner)
        env.close()
    (center, corner), (moved_center, moved_corner) = pixels["fast"], pixels["fast_moved_camera"]
    np.testing.assert_allclose(moved_center, center, atol=1e-6)  # turned about the table's centre
    assert np.linalg.norm(moved_corner - corner) > 3  # the rest seen from the side
    source, target = (_recorded(scene, steps=1).images[0].astype(float) for scene in ("fast", "fast_moved_camera"))
    assert np.abs(target.mean(axis=(0, 1)) - source.mean(axis=(0, 1))).max() < 5  # the same colours
    assert np.abs(target - source).mean() > 8  # in other places


def test_a_scene_is_not_replaced_by_another():
    env = MetaworldEnv(task=TASK, **MetaworldEnvConfig(task=TASK).gym_kwargs)
    try:
        apply_scene(env, "fast_recolored")
        apply_scene(env, "fast_recolored")  # again: nothing more to change
        with pytest.raises(RuntimeError, match="renders the fast_recolored scene already"):
            apply_scene(env, "fast_moved_camera")
    finally:
        env.close()


def test_a_dataset_records_the_place_its_demos_show(tmp_path):
    import json

    from lerobot_pad.datasets.metaworld import CollectConfig, CollectOutput, collect
    from lerobot_pad.datasets.metaworld.writer import CollectionError
    from lerobot_pad.metaworld.scene import SCENE_FILE, SCENE_SPECS, recorded_scene

    def run(scene: str) -> CollectConfig:
        return CollectConfig(tasks=TASK, episodes_per_task=1, dataset=CollectOutput(root=tmp_path / "video"),
                             workers=0, no_progress=True, image_size=SIZE, max_episode_steps=2, keep_failures=True,
                             scene=scene)

    assert collect(run("fast_moved_camera")).episodes_saved == 1
    assert recorded_scene(tmp_path / "video") == "fast_moved_camera"
    record = json.loads((tmp_path / "video" / SCENE_FILE).read_text())
    assert record["changes"] == SCENE_SPECS["fast_moved_camera"].record()
    assert record["changes"]["camera_yaw_degrees"] == 12.0
    with pytest.raises(CollectionError, match="rendered in the fast_moved_camera scene; --scene fast would mix"):
        collect(run("fast"))
