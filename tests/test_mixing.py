"""lerobot-pad-mix-datasets: the plan arithmetic, the co-training dataset it writes (features, modality
flags, zeros, resized images, tasks, robot-only stats), resuming after an interrupt, refusing another
plan, and a PAD training batch whose `pose_is_pad` survives LeRobot's preprocessor."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from lerobot.configs.types import FeatureType
from lerobot.datasets.factory import resolve_delta_timestamps
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from lerobot_pad.cli.mix_datasets import main
from lerobot_pad.compat import dataset_to_policy_features, finish_dataset
from lerobot_pad.datasets.mixing import (
    MIX_INFO,
    MixConfig,
    MixingError,
    MixJob,
    PlanMismatchError,
    SourceSpec,
    mix_datasets,
    plan_mix,
)
from lerobot_pad.datasets.writing import save_episode
from lerobot_pad.features import DEPTH, EXTRA_IS_PAD, POSE_IS_PAD

pytestmark = pytest.mark.filterwarnings("ignore::RuntimeWarning", "ignore::UserWarning")

ROBOT_LENGTHS, VIDEO_LENGTHS = [9, 10, 11], [8, 10, 12, 9]
ROBOT_TASKS, VIDEO_TASKS = (
    ["press the button", "open the drawer"],
    ["put the spoon in the pot", "fold the cloth"],
)
ROBOT_COLOUR, VIDEO_COLOUR, DEPTH_LEVEL = (200, 30, 30), (30, 60, 220), 120


def make_source(
    root: Path,
    *,
    fps: int,
    size: int,
    dim: int,
    lengths: list[int],
    tasks: list[str],
    colour: tuple[int, int, int],
    depth: bool = False,
    video: bool = False,
) -> Path:
    """A LeRobotDataset of uniform images (green channel = frame index) and states away from zero."""
    camera = {
        "dtype": "video" if video else "image",
        "shape": (size, size, 3),
        "names": ["height", "width", "channels"],
    }
    features = {
        "observation.image": camera,
        "observation.state": {"dtype": "float32", "shape": (dim,), "names": [f"s{i}" for i in range(dim)]},
        "action": {"dtype": "float32", "shape": (dim,), "names": [f"a{i}" for i in range(dim)]},
        "observation.environment_state": {"dtype": "float32", "shape": (3,), "names": None},
    }
    if depth:
        features[DEPTH] = dict(camera)
    dataset = LeRobotDataset.create(f"local/{root.name}", fps, features, root=root, use_videos=video)
    for episode, length in enumerate(lengths):
        for t in range(length):
            frame = {
                "observation.image": np.full((size, size, 3), (colour[0], 10 * t, colour[2]), np.uint8),
                "observation.state": np.full(dim, 0.5 + 0.1 * episode + 0.01 * t, np.float32),
                "action": np.full(dim, -0.5 - 0.02 * t, np.float32),
                "observation.environment_state": np.ones(3, np.float32),
                "task": tasks[episode % len(tasks)],
            }
            if depth:
                frame[DEPTH] = np.full((size, size, 3), DEPTH_LEVEL + t, np.uint8)
            dataset.add_frame(frame)
        save_episode(dataset)  # ours: LeRobot's video encoder would leave the suite real-time (scheduling.py)
    finish_dataset(dataset)
    return root


@pytest.fixture(scope="module")
def sources(tmp_path_factory) -> tuple[Path, Path]:
    base = tmp_path_factory.mktemp("sources")
    robot = make_source(
        base / "robot", fps=80, size=24, dim=4, lengths=ROBOT_LENGTHS, tasks=ROBOT_TASKS, colour=ROBOT_COLOUR
    )
    video = make_source(
        base / "bridge", fps=5, size=32, dim=7, lengths=VIDEO_LENGTHS, tasks=VIDEO_TASKS, colour=VIDEO_COLOUR
    )
    return robot, video


def config(robot_root: Path, video_roots: list[Path], root: Path, **overrides) -> MixConfig:
    settings = {
        "robot": SourceSpec(robot_root, "local/robot"),
        "videos": tuple(SourceSpec(v, "local/video") for v in video_roots),
        "root": root,
        "repo_id": "local/mix",
        "progress": False,
        "image_writer_threads": 2,
    }
    return MixConfig(**{**settings, **overrides})


@pytest.fixture(scope="module")
def mixed(sources, tmp_path_factory) -> Path:
    robot, video = sources
    root = tmp_path_factory.mktemp("mix") / "mix"
    summary = mix_datasets(config(robot, [video], root))
    assert not summary.interrupted and summary.episodes_written == len(summary.plan.episodes)
    return root


def plan_of(root: Path) -> list[list[int]]:
    return json.loads((root / MIX_INFO).read_text())["plan"]["episodes"]


def frames_of(root: Path) -> dict[str, list]:
    """Every column of the dataset at `root`, images as arrays."""
    rows = LeRobotDataset("local/mix", root=root).hf_dataset.with_format(None)[:]
    return {key: [np.asarray(v) if hasattr(v, "mode") else v for v in values] for key, values in rows.items()}


# ---- the plan ------------------------------------------------------------------------------------


def test_plan_repeats_the_robot_episodes_to_reach_the_fraction():
    plan = plan_mix([10, 10, 10], [[10, 10, 10, 10]], robot_fraction=0.7)
    # k=1: 30 robot / 10 video = 0.75; k=2: 60/30 = 0.667; k=3: 90/40 = 0.692 (closest); k>=4: all 40 video, >= 0.75.
    assert (plan.robot_repeats, plan.video_episodes_taken, plan.video_frames) == (3, 4, 40)
    assert plan.robot_frames == 90 and plan.robot_fraction == pytest.approx(90 / 130)
    assert len(plan.episodes) == 13 and sum(e.frames for e in plan.episodes) == 130
    assert sorted((e.episode, e.repeat) for e in plan.episodes if e.source == 0) == [
        (ep, r) for ep in range(3) for r in range(3)
    ]


def test_plan_uses_the_most_video_among_the_close_fractions():
    plan = plan_mix([10, 10, 10], [[10] * 100], robot_fraction=0.7, max_robot_repeats=10)
    # k=7 hits 0.7 exactly (210/300); k=10 is within 0.01 (300/430 = 0.698) and uses 130 video frames.
    assert (plan.robot_repeats, plan.video_frames, plan.video_episodes_taken) == (10, 130, 13)
    assert abs(plan.robot_fraction - 0.7) < 0.01
    first = plan.episodes[:10]  # interleaved in proportion: any prefix is already a mixture
    assert sum(e.frames for e in first if e.source == 0) / sum(e.frames for e in first) == pytest.approx(0.7)


def test_plan_is_seeded_and_says_when_video_is_scarce():
    lengths = [[3, 4, 5, 6, 7, 8]]
    assert plan_mix([20], lengths, 0.7, seed=1) == plan_mix([20], lengths, 0.7, seed=1)
    orders = {
        tuple(e.episode for e in plan_mix([20], lengths, 0.7, seed=s).episodes if e.source) for s in range(4)
    }
    assert len(orders) > 1
    scarce = plan_mix([10, 10, 10], [[5]], 0.7)
    assert (scarce.robot_repeats, scarce.video_frames) == (1, 5) and scarce.robot_fraction == pytest.approx(
        30 / 35
    )


def test_plan_of_the_fixture_sources(mixed):
    plan = plan_mix(ROBOT_LENGTHS, [VIDEO_LENGTHS], 0.7)
    assert [[e.source, e.episode, e.repeat, e.frames] for e in plan.episodes] == plan_of(mixed)
    robot = sum(f for s, _, _, f in plan_of(mixed) if s == 0)
    total = sum(f for *_, f in plan_of(mixed))
    assert robot / total == pytest.approx(plan.robot_fraction) and abs(plan.robot_fraction - 0.7) < 0.02


# ---- the dataset ---------------------------------------------------------------------------------


def test_features_flags_zeros_images_and_tasks(mixed, sources):
    meta = LeRobotDataset("local/mix", root=mixed).meta
    assert meta.fps == 80
    assert meta.features["observation.image"]["shape"] == (24, 24, 3)
    assert meta.features["observation.state"]["shape"] == (4,)
    assert meta.features["observation.state"]["names"] == ["s0", "s1", "s2", "s3"]
    assert meta.features["action"]["shape"] == (4,)
    assert meta.features[POSE_IS_PAD] == {"dtype": "bool", "shape": (1,), "names": None}
    assert "observation.environment_state" not in meta.features and DEPTH not in meta.features

    frames, plan = frames_of(mixed), plan_of(mixed)
    robot_src = frames_of(sources[0])
    assert len(frames["index"]) == meta.total_frames == sum(f for *_, f in plan)
    for i, episode in enumerate(frames["episode_index"]):
        source, source_episode, _, _ = plan[episode]
        t = frames["frame_index"][i]
        image, pad = frames["observation.image"][i], frames[POSE_IS_PAD][i]
        assert image.shape == (24, 24, 3) and image[0, 0, 1] == 10 * t
        if source == 0:
            assert pad is False and tuple(image[0, 0, [0, 2]]) == ROBOT_COLOUR[::2]
            j = sum(ROBOT_LENGTHS[:source_episode]) + t
            assert frames["observation.state"][i] == robot_src["observation.state"][j]
            assert frames["action"][i] == robot_src["action"][j]
            assert meta.tasks.iloc[frames["task_index"][i]].name == ROBOT_TASKS[source_episode % 2]
        else:  # resized from 32x32, uniform colours survive exactly
            assert pad is True and tuple(image[0, 0, [0, 2]]) == VIDEO_COLOUR[::2]
            assert frames["observation.state"][i] == [0.0] * 4 and frames["action"][i] == [0.0] * 4
            assert meta.tasks.iloc[frames["task_index"][i]].name == VIDEO_TASKS[source_episode % 2]
    assert frames["timestamp"][:3] == pytest.approx([0.0, 1 / 80, 2 / 80])


def test_state_and_action_stats_come_from_the_robot_frames(mixed, sources):
    stats = LeRobotDataset("local/mix", root=mixed).meta.stats
    robot_stats = LeRobotDataset("local/robot", root=sources[0]).meta.stats
    for key in ("observation.state", "action"):
        for stat in ("min", "max", "mean", "std", "q01", "q99"):
            np.testing.assert_allclose(stats[key][stat], robot_stats[key][stat], rtol=1e-5, atol=1e-6)
    assert stats["observation.state"]["min"].min() >= 0.5  # not widened by the video frames' zeros
    assert stats["action"]["max"].max() <= -0.5
    plan = plan_of(mixed)
    robot_frames = sum(f for s, _, _, f in plan if s == 0)
    assert stats["observation.state"]["count"][0] == robot_frames  # repeats counted
    assert stats[POSE_IS_PAD]["mean"][0] == pytest.approx(1 - robot_frames / sum(f for *_, f in plan))
    assert stats["observation.image"]["mean"].shape == (3, 1, 1)


def test_resume_after_an_interrupt_equals_an_uninterrupted_run(mixed, sources, tmp_path, monkeypatch):
    robot, video = sources
    root = tmp_path / "mix"
    calls = {"n": 0}
    original = LeRobotDataset.save_episode

    def interrupted_save(self, *args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 3:  # the third episode's frames are added, its save is cut
            raise KeyboardInterrupt
        return original(self, *args, **kwargs)

    monkeypatch.setattr(LeRobotDataset, "save_episode", interrupted_save)
    first = mix_datasets(config(robot, [video], root))
    monkeypatch.undo()
    assert first.interrupted and first.episodes_written == 2
    partial = LeRobotDataset("local/mix", root=root)
    assert partial.meta.total_episodes == 2 and not (root / "images").exists()
    assert LeRobotDataset("local/mix", root=root).meta.stats["observation.state"]["min"].min() >= 0.5

    second = mix_datasets(config(robot, [video], root))
    assert not second.interrupted and second.episodes_before == 2
    assert second.episodes_written == len(second.plan.episodes) - 2
    resumed, reference = frames_of(root), frames_of(mixed)
    assert resumed.keys() == reference.keys()
    for key in reference:
        assert len(resumed[key]) == len(reference[key])
        for a, b in zip(resumed[key], reference[key], strict=True):
            np.testing.assert_array_equal(a, b, err_msg=key)
    assert (root / MIX_INFO).read_text() == (mixed / MIX_INFO).read_text()
    a, b = (LeRobotDataset("local/mix", root=r).meta.stats for r in (root, mixed))
    for key in b:
        for stat in b[key]:
            np.testing.assert_allclose(a[key][stat], b[key][stat], rtol=1e-6, err_msg=f"{key}/{stat}")

    again = mix_datasets(config(robot, [video], root))  # complete: nothing to do
    assert again.episodes_written == 0 and again.episodes_before == len(again.plan.episodes)


def test_another_plan_for_an_existing_root_is_refused(mixed, sources, tmp_path):
    robot, video = sources
    with pytest.raises(PlanMismatchError, match=r"robot_fraction: 0\.7 recorded, 0\.5 now.*pad_mix\.json"):
        MixJob(config(robot, [video], mixed, robot_fraction=0.5))
    other = make_source(
        tmp_path / "other", fps=5, size=32, dim=7, lengths=[5, 6], tasks=VIDEO_TASKS, colour=VIDEO_COLOUR
    )
    with pytest.raises(PlanMismatchError, match=r"videos: 1 recorded, 2 now"):
        MixJob(config(robot, [video, other], mixed))
    with pytest.raises(PlanMismatchError, match=r"videos\[0\]\.episodes: 4 recorded, 2 now"):
        MixJob(config(robot, [other], mixed))


def test_bad_input_is_named(sources, tmp_path):
    robot, video = sources
    with pytest.raises(MixingError, match="is not a LeRobot dataset"):
        MixJob(config(tmp_path / "missing", [video], tmp_path / "out"))
    with pytest.raises(MixingError, match="--robot_fraction must be between 0 and 1"):
        MixJob(config(robot, [video], tmp_path / "out", robot_fraction=1.0))
    with pytest.raises(MixingError, match="has no camera 'observation.images.top'"):
        MixJob(
            config(
                robot,
                [video],
                tmp_path / "out",
                robot=SourceSpec(robot, "r", camera="observation.images.top"),
            )
        )
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "file").write_text("x")
    with pytest.raises(MixingError, match="exists and is not a LeRobot dataset"):
        MixJob(config(robot, [video], tmp_path / "junk"))


def test_cli_prints_the_plan_and_the_achieved_fraction(sources, tmp_path, capsys):
    robot, video = sources
    out = tmp_path / "cli"
    argv = [
        "--robot",
        f"{robot}=local/robot",
        "--video",
        str(video),
        "--dataset.root",
        str(out),
        "--dataset.repo_id",
        "local/mix",
        "--image_size",
        "16",
        "--video_stride",
        "2",
        "--no_progress",
    ]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    plan = plan_mix(ROBOT_LENGTHS, [[(n + 1) // 2 for n in VIDEO_LENGTHS]], 0.7)
    assert f"robot fraction: {plan.robot_fraction:.4f}" in printed
    assert f"Robot fraction of the file: {plan.robot_fraction:.4f}" in printed
    assert (
        "0.0125 s per output step" in printed and "0.4 s per output step" in printed
    )  # 80 fps; 5 fps, stride 2
    assert "robot features not carried over: observation.environment_state" in printed
    meta = LeRobotDataset("local/mix", root=out).meta
    assert meta.features["observation.image"]["shape"] == (16, 16, 3)
    assert (
        main(
            [
                "--robot",
                str(tmp_path / "nothing"),
                "--video",
                str(video),
                "--dataset.root",
                str(tmp_path / "o"),
                "--dataset.repo_id",
                "x/y",
            ]
        )
        == 2
    )
    assert "no meta/info.json" in capsys.readouterr().err


def test_depth_is_resized_and_flagged(sources, tmp_path):
    _, video = sources
    robot = make_source(
        tmp_path / "robot_depth",
        fps=80,
        size=24,
        dim=4,
        lengths=[6, 7],
        tasks=ROBOT_TASKS,
        colour=ROBOT_COLOUR,
        depth=True,
    )
    root = tmp_path / "mix"
    mix_datasets(config(robot, [video], root, image_size=16))
    meta = LeRobotDataset("local/mix", root=root).meta
    assert meta.features[DEPTH]["shape"] == (16, 16, 3) and meta.features[EXTRA_IS_PAD]["shape"] == (1,)
    frames = frames_of(root)
    for depth, extra, pose, t in zip(
        frames[DEPTH], frames[EXTRA_IS_PAD], frames[POSE_IS_PAD], frames["frame_index"], strict=True
    ):
        assert depth.shape == (16, 16, 3) and extra == pose
        assert (depth == 0).all() if pose else (depth == DEPTH_LEVEL + t).all()
    assert meta.stats[DEPTH]["min"].min() >= DEPTH_LEVEL / 255 - 1e-6  # robot-only, like state and action


def test_video_stored_source_with_a_stride(sources, tmp_path):
    robot, _ = sources
    video = make_source(
        tmp_path / "encoded",
        fps=5,
        size=32,
        dim=7,
        lengths=[8, 9],
        tasks=VIDEO_TASKS,
        colour=VIDEO_COLOUR,
        video=True,
    )
    root = tmp_path / "mix"
    summary = mix_datasets(config(robot, [video], root, videos=(SourceSpec(video, "local/enc", stride=2),)))
    frames = frames_of(root)
    video_rows = [i for i, pad in enumerate(frames[POSE_IS_PAD]) if pad]
    assert len(video_rows) == summary.plan.video_frames and summary.plan.video_frames_available == 4 + 5
    for i in video_rows:  # every 2nd source frame: green channel 10 * 2t (AV1 is lossy)
        assert abs(int(frames["observation.image"][i][8, 8, 1]) - 20 * frames["frame_index"][i]) <= 8
        assert abs(int(frames["observation.image"][i][8, 8, 2]) - VIDEO_COLOUR[2]) <= 8


# ---- a PAD training batch ------------------------------------------------------------------------


def test_pose_is_pad_reaches_the_policy_through_the_preprocessor(mixed):
    from lerobot_pad import PadConfig, PadPolicy, make_pad_pre_post_processors

    meta = LeRobotDataset("local/mix", root=mixed).meta
    features = dataset_to_policy_features(meta.features)
    assert POSE_IS_PAD not in features  # not a policy input: it rides along as complementary data
    cfg = PadConfig(
        input_features={k: f for k, f in features.items() if f.type is not FeatureType.ACTION},
        output_features={k: f for k, f in features.items() if f.type is FeatureType.ACTION},
        device="cpu",
        model_size="tiny",
        depth=2,
        hidden_size=32,
        num_heads=2,
        image_size=16,
        n_future_frames=2,
        frame_interval=2,
        num_inference_steps=2,
        latent_cache="off",  # LeRobot decodes the k+1 frames (a policy without dataset_meta has no cache)
    )
    dataset = LeRobotDataset("local/mix", root=mixed, delta_timestamps=resolve_delta_timestamps(cfg, meta))
    plan = plan_of(mixed)
    starts = np.cumsum([0] + [f for *_, f in plan])
    robot_frame = int(starts[[s for s, *_ in plan].index(0)])
    video_frame = int(starts[[s for s, *_ in plan].index(1)])
    loader = torch.utils.data.DataLoader(
        torch.utils.data.Subset(dataset, [robot_frame, video_frame]), batch_size=2
    )
    batch = next(iter(loader))
    policy = PadPolicy(cfg, dataset_stats=meta.stats)
    preprocessor, _ = make_pad_pre_post_processors(cfg, dataset_stats=meta.stats)
    processed = preprocessor(batch)
    assert POSE_IS_PAD in processed
    assert processed[POSE_IS_PAD].flatten().tolist() == [False, True]
    assert processed["observation.image"].shape == (2, 3, 3, 24, 24)
    state = processed["observation.state"]
    assert state[0].abs().max() <= 1 + 1e-5  # robot state min-max normalised with robot-only stats
    assert processed["task"][1] in VIDEO_TASKS and processed["task"][0] in ROBOT_TASKS
    assert policy.config.input_features.keys() == {"observation.image", "observation.state"}


def test_a_dataset_without_episodes_it_did_not_write_is_kept(sources, tmp_path):
    """A LeRobot dataset at --dataset.root that holds no episodes yet, written by someone else: refused, not deleted."""
    robot, video = sources
    foreign = tmp_path / "foreign"
    features = {"observation.state": {"dtype": "float32", "shape": (2,), "names": None}}
    finish_dataset(LeRobotDataset.create("someone/else", fps=10, features=features, root=foreign, use_videos=False))
    assert json.loads((foreign / "meta" / "info.json").read_text())["total_episodes"] == 0
    with pytest.raises(PlanMismatchError, match="did not write"):
        MixJob(config(robot, [video], foreign))
    assert (foreign / "meta" / "info.json").is_file()


def test_a_two_camera_robot_mixed_with_slower_video_keeps_both_cameras_and_seconds(sources, tmp_path):
    """An SO-100-shaped recording (front + wrist, 30 fps) co-trained with Bridge-format video (one camera,
    5 fps): both robot cameras are carried, the video frames mark the wrist missing, --match_fps resamples
    the video to 30 fps, and PAD trains on the mixture with a horizon in seconds, the wrist masked."""
    from conftest import config_for_dataset

    from lerobot_pad import PadPolicy
    from lerobot_pad.datasets.so100_like import CAMERAS, SO100_REPO_ID, make_so100_like_dataset
    from lerobot_pad.features import camera_is_pad
    from lerobot_pad.loading import open_dataset

    _, video = sources
    robot = tmp_path / "so100"
    make_so100_like_dataset(robot, episodes=2, length=12, height=24, width=32)
    with pytest.raises(MixingError, match="drop --video_stride"):
        config(robot, [video], tmp_path / "x", match_fps=True,
               videos=(SourceSpec(video, "local/video", stride=2),)).validate()
    settings = config(robot, [video], tmp_path / "mix", match_fps=True, image_size=16, robot_fraction=0.4,
                      robot=SourceSpec(robot, SO100_REPO_ID))
    job = MixJob(settings)
    assert "resampled to 30 fps" in job.describe()
    assert [job.videos[0].seconds_per_step] == [pytest.approx(1 / 30)]
    assert job.videos[0].lengths() == [6 * n for n in VIDEO_LENGTHS]  # 5 fps -> 30 fps: each frame 6 times
    summary = job.run()
    assert not summary.interrupted
    wrist, wrist_pad = CAMERAS[1], camera_is_pad(CAMERAS[1])
    dataset = LeRobotDataset("local/mix", root=tmp_path / "mix")
    front = CAMERAS[0]
    assert {front, wrist, wrist_pad} <= set(dataset.meta.features)  # the robot's own names: it deploys as is
    assert "observation.image" not in dataset.meta.features
    robot_rows = [i for i in range(len(dataset)) if not bool(dataset[i][POSE_IS_PAD])]
    video_rows = [i for i in range(len(dataset)) if bool(dataset[i][POSE_IS_PAD])]
    assert robot_rows and video_rows
    assert not bool(dataset[robot_rows[0]][wrist_pad]) and bool(dataset[video_rows[0]][wrist_pad])
    assert float(dataset[video_rows[0]][wrist].max()) == 0.0  # black, and flagged
    first = video_rows[0]  # a video episode's first 6 output steps are its first source frame
    assert all(torch.equal(dataset[first][front], dataset[first + j][front]) for j in range(6))
    assert not torch.equal(dataset[first][front], dataset[first + 6][front])

    policy_config = config_for_dataset(dataset.meta.features, model_size="tiny", depth=1, hidden_size=32,
                                       num_heads=2, patch_size=4, image_size=16, frame_interval_s=0.2,
                                       latent_cache="off")
    policy = PadPolicy(policy_config, dataset_stats=dataset.meta.stats, dataset_meta=dataset.meta)
    assert policy.config.camera_keys == [front, wrist] and policy.config.frame_interval == 6
    loader = torch.utils.data.DataLoader(open_dataset(policy.config, tmp_path / "mix", "local/mix"), batch_size=8,
                                         shuffle=True, generator=torch.Generator().manual_seed(0))
    from lerobot.policies.factory import make_pre_post_processors

    preprocessor, _ = make_pre_post_processors(policy.config, dataset_stats=dataset.meta.stats)
    batch = preprocessor(next(iter(loader)))
    video = batch[POSE_IS_PAD].reshape(-1).bool()
    assert video.any() and (~video).any() and torch.equal(batch[wrist_pad].reshape(-1).bool(), video)

    def loss_of(b):
        torch.manual_seed(0)
        return float(policy.forward(b)[0].detach())

    other_wrist = batch[wrist].clone()
    other_wrist[video] = torch.rand_like(other_wrist[video])  # the video rows' (flagged) wrist pictures
    assert loss_of(dict(batch, **{wrist: other_wrist})) == pytest.approx(loss_of(batch), rel=1e-6)
    other_wrist[~video] = torch.rand_like(other_wrist[~video])  # a robot row's wrist counts
    assert loss_of(dict(batch, **{wrist: other_wrist})) != pytest.approx(loss_of(batch), rel=1e-6)


def test_a_few_demos_per_task_and_the_other_episodes_as_video(tmp_path):
    """The few-demo experiment's data: from one collection, the first 2 episodes of each task are robot
    demos, the others video-only, never both, at the requested robot fraction."""
    collection = make_source(tmp_path / "collection", fps=10, size=16, dim=4, lengths=[6] * 8, tasks=ROBOT_TASKS[:2],
                             colour=ROBOT_COLOUR)  # 8 episodes alternating over 2 tasks
    with pytest.raises(MixingError, match="would be both robot demos and video"):
        MixJob(config(collection, [collection], tmp_path / "bad", robot=SourceSpec(collection, "local/c", per_task=2),
                      videos=(SourceSpec(collection, "local/c", skip_per_task=1),)))
    root = tmp_path / "few"
    assert main(["--robot", f"{collection}=local/c", "--robot_episodes_per_task", "2", "--video", f"{collection}=local/c",
                 "--video_skip_episodes_per_task", "2", "--dataset.root", str(root), "--dataset.repo_id", "local/few",
                 "--robot_fraction", "0.4", "--no_progress"]) == 0
    record = json.loads((root / "meta" / "pad_mix.json").read_text())
    assert record["request"]["robot"]["episodes_taken"] == [0, 1, 2, 3]  # 2 per task (tasks alternate)
    assert record["request"]["videos"][0]["episodes_taken"] == [4, 5, 6, 7]
    rows = record["plan"]["episodes"]
    robot = [(source, episode) for source, episode, *_ in rows if source == 0]
    assert sorted({e for _, e in robot}) == [0, 1, 2, 3]  # positions in the robot's taken episodes
    assert record["plan"]["robot_fraction"] == pytest.approx(0.4, abs=0.1)
    dataset = LeRobotDataset("local/few", root=root)
    flags = torch.stack([dataset[i][POSE_IS_PAD] for i in range(len(dataset))]).flatten()
    assert 0 < float((~flags).float().mean()) < 1


def test_sources_of_two_scenes_are_refused_and_the_mixture_records_theirs(sources, tmp_path):
    import shutil

    from lerobot_pad.metaworld.scene import record_scene, scene_record

    robot, video = (Path(shutil.copytree(s, tmp_path / s.name)) for s in sources)
    record_scene(robot, "fast")  # demos of the fast scene; the video records none (real video, say)
    summary = mix_datasets(config(robot, [video], tmp_path / "mix"))
    assert summary.episodes_written == len(summary.plan.episodes) and scene_record(tmp_path / "mix") == "fast"
    assert scene_record(tmp_path / "plain") is None
    record_scene(video, "default")
    with pytest.raises(MixingError, match="rendered in different scenes"):
        MixJob(config(robot, [video], tmp_path / "other"))


def test_video_of_another_place_is_mixed_on_purpose_and_the_mixture_records_both(sources, tmp_path):
    import shutil

    from lerobot_pad.metaworld.scene import SCENE_FILE, record_scene, scene_record

    robot, video = (Path(shutil.copytree(s, tmp_path / s.name)) for s in sources)
    record_scene(robot, "fast")
    with pytest.raises(MixingError, match=f"{video} records none"):  # real video, say: not a Meta-World scene
        MixJob(config(robot, [video], tmp_path / "none", video_in_another_scene=True))
    record_scene(video, "fast")
    with pytest.raises(MixingError, match=r"the robot demos' scene \(fast\); drop the flag"):
        MixJob(config(robot, [video], tmp_path / "same", video_in_another_scene=True))
    record_scene(video, "fast_recolored")  # demos of one place, video of the place the policy is deployed in
    summary = mix_datasets(config(robot, [video], tmp_path / "mix", video_in_another_scene=True))
    assert summary.episodes_written == len(summary.plan.episodes)
    assert scene_record(tmp_path / "mix") == "fast_recolored"  # the scene to evaluate in
    assert json.loads((tmp_path / "mix" / SCENE_FILE).read_text())["robot_scene"] == "fast"
    with pytest.raises(MixingError, match="rendered in different scenes"):  # never without the flag
        MixJob(config(robot, [video], tmp_path / "mix"))


def _parsed(argv: list[str]):
    """The `MixDatasetsConfig` lerobot-pad-mix-datasets parses from `argv` (LeRobot's parser), not run."""
    from lerobot_pad.cli.flags import run
    from lerobot_pad.cli.mix_datasets import LISTS, RENAMED, MixDatasetsConfig

    def capture(cfg):
        return cfg

    capture.__annotations__["cfg"] = MixDatasetsConfig  # a class, not this module's postponed string
    return run(capture, MixDatasetsConfig, argv, prog="mix", renamed=RENAMED, lists=LISTS)


def test_cli_takes_several_videos_as_one_list_and_per_video_values(capsys):
    """LeRobot's list form, `--video='[a,b]'` with a value or a list per video; the argparse tool's repeated
    `--video a --video b` is read as that list, with a note showing the list form."""
    out = ["--dataset.root=o", "--dataset.repo_id=me/o"]
    listed = _parsed(["--robot", "r=me/r", "--video=[a=me/a, b]", "--video_skip_episodes_per_task", "[3,0]",
                      "--video_stride=2", *out]).mix_config()
    assert [(v.root, v.repo_id, v.skip_per_task, v.stride) for v in listed.videos] == [
        (Path("a"), "me/a", 3, 2), (Path("b"), "local/b", 0, 2)]
    assert (listed.robot.repo_id, listed.root, listed.repo_id) == ("me/r", Path("o"), "me/o")
    assert capsys.readouterr().err == ""
    repeated = _parsed(["--robot", "r=me/r", "--video", "a=me/a", "--video_skip_episodes_per_task", "3", "--video",
                        "b", "--video_skip_episodes_per_task=0", "--video_stride=2", *out]).mix_config()
    assert repeated == listed
    err = capsys.readouterr().err
    assert "--video given 2 times, read as the list --video=[\"a=me/a\",\"b\"]" in err and "--video='[" in err
    single = _parsed(["--robot", "r", "--video", "data/bridge=local/bridge", *out]).mix_config()
    assert [(v.root, v.repo_id) for v in single.videos] == [(Path("data/bridge"), "local/bridge")]
    with pytest.raises(MixingError, match="--video_stride one value .* or a list of one per --video \\(2\\), not 3"):
        _parsed(["--robot", "r", "--video=[a,b]", "--video_stride=[1,2,3]", *out]).mix_config()
    with pytest.raises(MixingError, match="--dataset.root=<dir>"):
        _parsed(["--robot", "r", "--video", "v", "--dataset.repo_id=me/o"]).mix_config()
