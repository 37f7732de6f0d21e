"""The Meta-World expert-demo collector: task names, the dataset it writes (loadable with PAD's delta
timestamps, the pixels and state lerobot-eval shows a policy, the depth of the same camera), resuming,
interruptions, bad input and the package's import boundary.

Episodes are cut short (--max_episode_steps) and images small (64 px) to keep this to a few minutes.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("HF_HUB_OFFLINE", "1")

import ast
import gc
import json
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import config_for_dataset  # noqa: E402
from lerobot.datasets.factory import resolve_delta_timestamps
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from lerobot_pad.cli.collect_metaworld import main
from lerobot_pad.compat import MetaworldEnv, MetaworldEnvConfig
from lerobot_pad.datasets.metaworld import (
    DEPTH_FAR,
    DEPTH_NEAR,
    ENV_IMAGE_SIZE,
    CollectConfig,
    CollectOutput,
    DatasetMismatchError,
    collect,
    depth_frame,
    episode_seed,
    recording,
    resize_image,
)
from lerobot_pad.features import DEPTH
from lerobot_pad.metaworld.rendering import RenderingUnavailableError, check_rendering, close_rendering_env
from lerobot_pad.metaworld.tasks import (
    ALL_TASKS,
    PAPER_INSTRUCTIONS,
    TASK_GROUPS,
    TASK_NAME_TO_ID,
    UnknownTaskError,
    resolve_tasks,
    task_instruction,
)

TASK = "reach-v3"
IMAGE_SIZE = 64
SCRIPT = Path(sys.executable).parent / "lerobot-pad-collect-metaworld"


def small_run(root: Path, **overrides) -> CollectConfig:
    """Two successful reach-v3 episodes at 64 px, recorded in this process."""
    settings = {"tasks": TASK, "episodes_per_task": 2, "dataset": CollectOutput(root=root), "workers": 0,
                "no_progress": True, "image_size": IMAGE_SIZE, "max_episode_steps": 100}
    return CollectConfig(**{**settings, **overrides})


def short_failures(**overrides) -> dict:
    """Episodes of 5 steps, kept although the expert has not succeeded yet."""
    return {"image_size": IMAGE_SIZE, "max_episode_steps": 5, "keep_failures": True, **overrides}


@pytest.fixture(scope="module")
def collected(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("collect") / "reach"
    summary = collect(small_run(root))
    assert summary.episodes_saved == 2 and not summary.interrupted
    return root


@pytest.fixture(scope="module")
def collected_depth(tmp_path_factory) -> Path:
    """One 5-step reach-v3 episode with depth, through the command line."""
    root = tmp_path_factory.mktemp("collect") / "depth"
    command = f"--tasks {TASK} --episodes_per_task 1 --image_size {IMAGE_SIZE} --max_episode_steps 5"
    command += " --keep_failures --workers 0 --no_progress --depth"
    assert main([*command.split(), "--dataset.root", str(root)]) == 0
    return root


# ---- task names and instructions ---------------------------------------------------------------


def test_groups_cover_the_fifty_tasks_once():
    groups = [TASK_GROUPS[name] for name in ("easy", "medium", "hard", "very_hard")]
    assert sorted(task for group in groups for task in group) == sorted(ALL_TASKS)
    assert len(ALL_TASKS) == 50
    assert resolve_tasks("MT50") == resolve_tasks("all") == list(ALL_TASKS)


def test_resolve_tasks_keeps_order_and_drops_repeats():
    tasks = resolve_tasks("push-v3, metaworld-reach-v3,easy")
    assert tasks[:2] == ["push-v3", "reach-v3"]
    assert len(tasks) == len(set(tasks)) == 1 + len(TASK_GROUPS["easy"])


def test_unknown_task_lists_the_valid_names():
    with pytest.raises(UnknownTaskError, match="Unknown Meta-World task or group 'reach'") as err:
        resolve_tasks("reach")
    assert "very_hard" in str(err.value) and "reach-v3" in str(err.value)
    with pytest.raises(UnknownTaskError, match="use 'button-press-topdown-wall-v3'"):
        resolve_tasks("button-press-topdown-wall-v2")


def test_instructions_of_every_task():
    from lerobot_pad.compat import METAWORLD_TASK_DESCRIPTIONS as TASK_DESCRIPTIONS

    assert set(PAPER_INSTRUCTIONS) == set(ALL_TASKS)
    assert task_instruction("button-press-topdown-wall-v3", "paper") == "press the button"
    assert task_instruction("hand-insert-v3", "paper") == "put box into hole"
    assert all(task_instruction(task, "env") == TASK_DESCRIPTIONS[task] for task in ALL_TASKS)


# ---- the dataset ---------------------------------------------------------------------------------


def test_dataset_loads_with_pad_delta_timestamps(collected):
    meta = LeRobotDataset(TASK, root=collected).meta
    config = config_for_dataset(meta.features, latent_cache="off")  # LeRobot decodes the k+1 frames
    config.validate_features()
    delta_timestamps = resolve_delta_timestamps(config, meta)
    assert delta_timestamps["action"] == [i / 80 for i in range(12)]
    dataset = LeRobotDataset(TASK, root=collected, delta_timestamps=delta_timestamps)
    item = dataset[0]
    assert item["observation.image"].shape == (4, 3, IMAGE_SIZE, IMAGE_SIZE)
    assert item["observation.state"].shape == (4, 4)
    assert item["action"].shape == (12, 4)
    assert item["task"] == "Reach a goal position"


def test_features_match_lerobot_metaworld_mt50(collected):
    dataset = LeRobotDataset(TASK, root=collected)
    shapes = {key: (ft["dtype"], tuple(ft["shape"])) for key, ft in dataset.features.items()}
    assert shapes["observation.image"] == ("image", (IMAGE_SIZE, IMAGE_SIZE, 3))
    assert shapes["observation.state"] == ("float32", (4,))
    assert shapes["observation.environment_state"] == ("float32", (39,))
    assert shapes["action"] == ("float32", (4,))
    assert shapes["next.success"] == ("bool", (1,))
    assert shapes["task_id"] == ("int16", (1,))
    assert dataset.fps == MetaworldEnvConfig().fps == 80
    assert dataset.meta.robot_type == "metaworld"
    assert list(dataset.meta.tasks.index) == [task_instruction(TASK, "env")]
    assert not (collected / "images").exists()  # temporary PNGs are gone, the frames are in parquet

    frames = dataset.hf_dataset.with_format("numpy")[:]
    assert np.all(frames["task_id"] == TASK_NAME_TO_ID[TASK])
    # observation.state is the raw observation's first 4 values (hand xyz, gripper opening).
    np.testing.assert_array_equal(frames["observation.state"], frames["observation.environment_state"][:, :4])
    assert np.abs(frames["action"]).max() <= 1.0
    for episode in range(2):
        success = frames["next.success"][frames["episode_index"] == episode].ravel()
        assert success[-1] and not success[:-1].any()  # successful demos, ending at the success


def test_first_frame_is_what_lerobot_eval_shows(collected):
    """Same pixels (orientation, camera) and state as the env lerobot-eval builds, for the same seed."""
    from lerobot.envs.factory import make_env

    from lerobot_pad.compat import policy_observation

    envs = make_env(MetaworldEnvConfig(task=TASK), n_envs=1)
    vector_env = envs[TASK][0]
    seed = episode_seed(0, TASK, slot=0, attempt=0)
    np.random.seed(seed)
    observation, _ = vector_env.reset(seed=seed)
    policy_input = policy_observation(vector_env, observation)
    vector_env.close()
    assert policy_input["observation.image"].shape == (1, 3, ENV_IMAGE_SIZE, ENV_IMAGE_SIZE)
    pixels = (policy_input["observation.image"][0].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)

    frame = LeRobotDataset(TASK, root=collected)[0]
    recorded = (frame["observation.image"].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
    np.testing.assert_array_equal(recorded, resize_image(pixels, IMAGE_SIZE))
    np.testing.assert_allclose(
        frame["observation.state"].numpy(), policy_input["observation.state"][0].numpy()
    )


def test_video_frames_decode_with_pyav(tmp_path):
    root = tmp_path / "video"
    collect(small_run(root, episodes_per_task=1, video=True, **short_failures()))
    dataset = LeRobotDataset(TASK, root=root, video_backend="pyav")
    assert dataset.features["observation.image"]["dtype"] == "video"
    assert dataset.num_frames == 5
    assert dataset[4]["observation.image"].shape == (3, IMAGE_SIZE, IMAGE_SIZE)


# ---- depth ---------------------------------------------------------------------------------------


def test_depth_frame_maps_metres_linearly_onto_the_unit_range():
    metres = np.array([[DEPTH_NEAR - 0.1, DEPTH_NEAR + 0.25 * (DEPTH_FAR - DEPTH_NEAR)], [DEPTH_FAR, 60.0]])
    np.testing.assert_array_equal(depth_frame(metres.astype(np.float32), 2), [[0, 64], [255, 255]])


def test_depth_frames_load_in_the_unit_range(collected_depth, collected):
    dataset = LeRobotDataset(TASK, root=collected_depth)
    assert dataset.features[DEPTH]["dtype"] == "image"
    assert dataset.num_frames == 5
    depth = dataset[0][DEPTH]
    assert depth.shape == (3, IMAGE_SIZE, IMAGE_SIZE) and depth.dtype.is_floating_point
    assert depth.min() >= 0.0 and depth.max() <= 1.0 and depth.std() > 0.1  # not a constant picture
    assert (depth == depth[0]).all()  # one depth value, repeated in the three channels
    # Recording the depth changes nothing in the RGB frames: the same seed gives the same first image.
    rgb = LeRobotDataset(TASK, root=collected)[0]["observation.image"]
    np.testing.assert_array_equal(dataset[0]["observation.image"].numpy(), rgb.numpy())


def test_depth_is_mujocos_depth_of_the_camera_lerobot_renders(collected_depth):
    """MuJoCo's own depth renderer at the first frame's state, flipped as LeRobot flips the pixels."""
    import mujoco

    from lerobot_pad.compat import MetaworldEnv, metaworld_base_env

    env = MetaworldEnv(task=TASK, **MetaworldEnvConfig(task=TASK).gym_kwargs)
    seed = episode_seed(0, TASK, slot=0, attempt=0)
    np.random.seed(seed)
    env.reset(seed=seed)
    base = metaworld_base_env(env)
    renderer = mujoco.Renderer(base.model, ENV_IMAGE_SIZE, ENV_IMAGE_SIZE)
    renderer.enable_depth_rendering()
    renderer.update_scene(base.data, camera="corner2")
    metres = np.flip(renderer.render(), (0, 1))
    renderer.close()
    env.close()

    recorded = (LeRobotDataset(TASK, root=collected_depth)[0][DEPTH][0].numpy() * 255).round()
    difference = np.abs(recorded - depth_frame(metres, IMAGE_SIZE)).mean()  # in steps of 1/255 (6.3 mm)
    # Measured 0.5 (the renderers differ on some silhouette pixels); one pixel off gives 7.6, a flip 45+.
    assert difference < 1.5, difference


def test_depth_edges_are_where_the_rgb_edges_are(collected_depth):
    """Pixel (i, j) of depth and image see the same point: their edge maps agree, and less once flipped."""

    def edges(image: np.ndarray) -> np.ndarray:
        rows, cols = np.gradient(image)
        return np.hypot(rows, cols).ravel()

    def agreement(depth: np.ndarray, gray: np.ndarray) -> float:
        return float(np.corrcoef(edges(depth), edges(gray))[0, 1])

    dataset = LeRobotDataset(TASK, root=collected_depth)
    for t in (0, 4):
        depth, gray = dataset[t][DEPTH][0].numpy(), dataset[t]["observation.image"].mean(0).numpy()
        aligned = agreement(depth, gray)
        misaligned = [agreement(np.flip(depth, axes), gray) for axes in ((0, 1), 0, 1)]
        assert aligned > 0.5 and aligned > max(misaligned) + 0.25, (aligned, misaligned)


# ---- resuming and interruptions ------------------------------------------------------------------


def test_resume_collects_only_the_missing_episodes(collected, tmp_path):
    root = tmp_path / "resumed"
    shutil.copytree(collected, root)
    before = LeRobotDataset(TASK, root=root)[0]["observation.state"]

    summary = collect(small_run(root, episodes_per_task=3))
    assert (summary.existing_episodes, summary.episodes_saved) == (2, 1)
    dataset = LeRobotDataset(TASK, root=root)
    assert dataset.num_episodes == 3
    assert list(dataset.meta.episodes["episode_index"]) == [0, 1, 2]
    np.testing.assert_array_equal(dataset[0]["observation.state"], before)

    assert collect(small_run(root, episodes_per_task=3)).episodes_saved == 0  # nothing left to do


def test_a_smaller_collection_with_the_same_seed_holds_the_first_demos_of_a_larger_one(collected, tmp_path):
    """Each demo is seeded by its task and slot: the few-demo experiment's robot demos (3 per task) are the
    first 3 of the fair comparison's 20."""
    collect(small_run(tmp_path / "one", episodes_per_task=1))
    small, large = LeRobotDataset(TASK, root=tmp_path / "one"), LeRobotDataset(TASK, root=collected)
    assert small.num_frames == int(large.meta.episodes["length"][0])
    for i in range(small.num_frames):
        for key in ("observation.state", "action", "observation.image"):
            np.testing.assert_array_equal(small[i][key], large[i][key])


def test_a_closed_envs_leftovers_leave_the_next_envs_frames_alone():
    """gymnasium frees an offscreen viewer's MuJoCo render context at some later garbage collection. After
    close_rendering_env, that collection, coming once the next env has rendered, leaves the next env's
    frames as they were (after a plain close() they are black from then on: every pixel 0)."""

    def rendered(task: str) -> tuple[MetaworldEnv, np.ndarray]:
        env = MetaworldEnv(task=task, **MetaworldEnvConfig(task=task).gym_kwargs)
        return env, env.reset(seed=0)[0]["pixels"]

    first, _ = rendered(TASK)
    close_rendering_env(first)
    leftover = [first]  # kept alive past the next env's first render, as an object cycle keeps it
    del first
    second, before = rendered("push-v3")
    leftover.clear()
    gc.collect()
    after = second.step(np.zeros(4, dtype=np.float32))[0]["pixels"]
    close_rendering_env(second)
    assert before.any() and after.any()
    assert np.abs(after.astype(int) - before.astype(int)).mean() < 5  # the same view, one step later


def test_a_black_frame_stops_the_collection_and_keeps_the_complete_episodes(tmp_path, monkeypatch, capsys):
    """A frame whose every pixel is 0 stops the collector with an error that names the task; the episodes
    saved before it stay, and nothing of the black one is written."""
    env_class, record_episode = recording._expert_view_env_class(), recording.ExpertRecorder.record_episode
    format_raw_obs, episodes = env_class._format_raw_obs, []

    def counted(self, task, seed):
        episodes.append(seed)
        return record_episode(self, task, seed)

    def blackened_in_the_second_episode(self, raw_observation):
        observation = format_raw_obs(self, raw_observation)
        if len(episodes) == 2:
            observation["pixels"] = np.zeros_like(observation["pixels"])
        return observation

    monkeypatch.setattr(recording.ExpertRecorder, "record_episode", counted)
    monkeypatch.setattr(env_class, "_format_raw_obs", blackened_in_the_second_episode)
    root = tmp_path / "black"
    command = f"--tasks {TASK} --episodes_per_task 2 --image_size {IMAGE_SIZE} --max_episode_steps 100"
    assert main([*command.split(), "--workers", "0", "--no_progress", "--dataset.root", str(root)]) == 2
    error = capsys.readouterr().err
    assert f"of a {TASK} episode" in error and "rendered all black" in error
    saved = LeRobotDataset(TASK, root=root)
    assert saved.num_episodes == 1 and saved[0]["observation.image"].any()


@pytest.mark.parametrize("failing_save", [1, 3])
def test_error_while_writing_leaves_only_complete_episodes(tmp_path, monkeypatch, failing_save):
    """An error after the frames of an episode were added but before it was saved leaves no trace of it."""
    save_episode = LeRobotDataset.save_episode
    calls = []

    def save_or_fail(self, *args, **kwargs):
        calls.append(1)
        if len(calls) == failing_save:
            raise OSError("disk full")
        return save_episode(self, *args, **kwargs)

    monkeypatch.setattr(LeRobotDataset, "save_episode", save_or_fail)
    root = tmp_path / "crashed"
    with pytest.raises(OSError, match="disk full"):
        collect(small_run(root, episodes_per_task=4, **short_failures()))
    if failing_save == 1:
        assert not root.exists()  # nothing was saved: nothing is left
        return
    dataset = LeRobotDataset(TASK, root=root)
    assert dataset.num_episodes == failing_save - 1
    assert dataset.num_frames == 5 * (failing_save - 1)
    assert not (root / "images").exists()


@pytest.mark.parametrize(
    "interrupt",
    [
        pytest.param(lambda pid: os.killpg(pid, signal.SIGINT), id="ctrl-c"),  # to the whole process group
        pytest.param(lambda pid: os.kill(pid, signal.SIGTERM), id="kill"),  # to the main process only
    ],
)
def test_interrupt_keeps_the_complete_episodes(tmp_path, interrupt):
    """The command, recording with two workers, interrupted after some episodes were saved."""
    root = tmp_path / "interrupted"
    command = [str(SCRIPT), "--tasks", TASK, "--episodes_per_task", "50", "--dataset.root", str(root)]
    command += ["--image_size", str(IMAGE_SIZE), "--max_episode_steps", "10", "--keep_failures"]
    command += ["--workers", "2", "--no_progress"]
    process = subprocess.Popen(
        command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True
    )
    deadline = time.monotonic() + 300
    while saved_episodes(root) < 2:
        assert process.poll() is None, process.communicate()[0]
        assert time.monotonic() < deadline, "no episode saved in time"
        time.sleep(0.2)
    interrupt(process.pid)
    output, _ = process.communicate(timeout=120)

    assert process.returncode == 130, output
    assert "Run the same command again" in output
    dataset = LeRobotDataset(TASK, root=root)
    assert 2 <= dataset.num_episodes < 50
    assert f"Interrupted: {dataset.num_episodes} episodes ({dataset.num_frames} frames) saved" in output
    assert list(dataset.meta.episodes["length"]) == [10] * dataset.num_episodes
    assert not (root / "images").exists()


def saved_episodes(root: Path) -> int:
    try:
        return json.loads((root / "meta" / "info.json").read_text())["total_episodes"]
    except (FileNotFoundError, json.JSONDecodeError):
        return 0


# ---- bad input -----------------------------------------------------------------------------------


def test_cli_rejects_an_unknown_task(tmp_path, capsys):
    assert main(["--tasks", "easy,pick-v3", "--dataset.root", str(tmp_path / "never")]) == 2
    error = capsys.readouterr().err
    assert "Unknown Meta-World task or group 'pick-v3'" in error and "pick-place-v3" in error
    assert not (tmp_path / "never").exists()


def test_missing_gl_backend_says_what_to_install(tmp_path, monkeypatch):
    monkeypatch.setenv("MUJOCO_GL", "nonexistent")
    with pytest.raises(RenderingUnavailableError) as err:
        check_rendering()
    for hint in ("MUJOCO_GL='nonexistent'", "MUJOCO_GL=egl", "libegl1", "MUJOCO_GL=osmesa", "libosmesa6"):
        assert hint in str(err.value)
    with pytest.raises(RenderingUnavailableError):
        collect(small_run(tmp_path / "never"))
    assert not (tmp_path / "never").exists()


def test_refuses_a_dataset_with_other_features(collected, tmp_path):
    root = tmp_path / "other"
    shutil.copytree(collected, root)
    info = (root / "meta" / "info.json").read_text()
    with pytest.raises(DatasetMismatchError, match="other features.*observation.image: found") as err:
        collect(small_run(root, episodes_per_task=3, image_size=32))
    assert "--image_size" in str(err.value)
    with pytest.raises(DatasetMismatchError, match="labelled"):
        collect(small_run(root, episodes_per_task=3, instruction="paper"))
    assert (root / "meta" / "info.json").read_text() == info


def test_resumes_a_depth_dataset_only_with_depth(collected_depth, collected, tmp_path):
    root = tmp_path / "depth"
    shutil.copytree(collected_depth, root)
    info = (root / "meta" / "info.json").read_text()
    match = r"other features.*observation.images.depth: found \('image'"
    with pytest.raises(DatasetMismatchError, match=match) as err:
        collect(small_run(root, episodes_per_task=2, **short_failures()))
    assert "--depth" in str(err.value)
    assert (root / "meta" / "info.json").read_text() == info

    summary = collect(small_run(root, episodes_per_task=2, **short_failures(depth=True)))
    assert (summary.existing_episodes, summary.episodes_saved) == (1, 1)
    dataset = LeRobotDataset(TASK, root=root)
    assert dataset.num_episodes == 2 and dataset[9][DEPTH].shape == (3, IMAGE_SIZE, IMAGE_SIZE)

    without_depth = tmp_path / "rgb"
    shutil.copytree(collected, without_depth)
    with pytest.raises(DatasetMismatchError, match="observation.images.depth: found nothing"):
        collect(small_run(without_depth, depth=True))


def test_refuses_a_folder_that_is_not_a_dataset(tmp_path):
    (tmp_path / "notes.txt").write_text("mine")
    with pytest.raises(DatasetMismatchError, match="is not a LeRobot dataset"):
        collect(small_run(tmp_path))
    assert [p.name for p in tmp_path.iterdir()] == ["notes.txt"]


def test_refuses_a_dataset_that_does_not_load(collected, tmp_path):
    """What a SIGKILL leaves: info.json counts episodes whose metadata never reached the disk."""
    root = tmp_path / "killed"
    shutil.copytree(collected, root)
    shutil.rmtree(root / "meta" / "episodes")
    with pytest.raises(DatasetMismatchError, match="does not load .FileNotFoundError.*meta/episodes"):
        collect(small_run(root, episodes_per_task=3))
    assert not (root / "meta" / "episodes").exists()


# ---- imports -------------------------------------------------------------------------------------


def test_the_collector_imports_neither_the_policy_nor_the_command_line():
    """datasets/metaworld depends on LeRobot, lerobot_pad.metaworld and lerobot_pad.features only."""
    allowed = ("lerobot_pad.datasets", "lerobot_pad.metaworld", "lerobot_pad.features", "lerobot_pad.compat")
    package = Path(__file__).parents[1] / "lerobot_pad" / "datasets" / "metaworld"
    for module in package.glob("*.py"):
        for node in ast.walk(ast.parse(module.read_text())):
            names = [node.module or ""] if isinstance(node, ast.ImportFrom) else []
            names += [alias.name for alias in node.names] if isinstance(node, ast.Import) else []
            for name in names:
                assert not name.startswith("lerobot_pad") or name.startswith(allowed), (module.name, name)
