"""The env's fast scene (lerobot_pad.metaworld.scene): demos recorded in it show the policy what
lerobot-pad-eval --scene=fast shows it, its pictures are not the default scene's, and it is set before
the env's first render or not at all."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
import pytest

from lerobot_pad.compat import MetaworldEnv, MetaworldEnvConfig, metaworld_base_env
from lerobot_pad.datasets.metaworld.recording import ExpertRecorder, RecordingSettings, episode_seed, resize_image
from lerobot_pad.metaworld.scene import apply_scene, metaworld_scene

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
    assert "--scene must be one of ('default', 'fast'), got 'dark'" in capsys.readouterr().err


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
