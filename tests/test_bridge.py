"""The BridgeData-v2 raw converter on a tiny generated raw tree in the release's exact layout."""

from __future__ import annotations

import json
import os
import pickle
import signal
from pathlib import Path

import numpy as np
import pytest
from conftest import config_for_dataset  # noqa: E402
from lerobot.datasets.factory import resolve_delta_timestamps
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from PIL import Image

from lerobot_pad.cli.convert_bridge import main
from lerobot_pad.datasets import bridge
from lerobot_pad.datasets.bridge import (
    SKIPPED_FILE,
    SOURCES_FILE,
    BridgeError,
    BridgeOutput,
    ConvertConfig,
    DatasetMismatchError,
    TrajectorySkipped,
    align,
    convert,
    find_trajectories,
    load_pickle,
    read_instruction,
)
from lerobot_pad.features import POSE_IS_PAD

# LeRobot's stats of the bool feature pose_is_pad warn at each episode.
pytestmark = pytest.mark.filterwarnings("ignore:Converting input from bool:RuntimeWarning")

OLD = "rss/toykitchen1/put_pot/00/2021-06-01_10-00-00"  # before 2021-07-23: one step of camera latency
NEW = "rss/toykitchen2/open_drawer/01/2022-01-05_12-30-00"
LMDB = "rss/toykitchen2/open_drawer/01/2021-09-01_00-00-00_lmdb"
W, H = 64, 48


class _RunsCode:
    """Unpickling this would run `touch <marker>`: the converter must refuse it."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return os.system, (f"touch {self.marker}",)


def _write_trajectory(
    folder: Path,
    length: int,
    seed: int,
    lang: str | None = None,
    action_format: str = "dicts",
    n_actions: int | None = None,
) -> dict:
    """One raw trajectory; frame t is a picture of brightness 20 t + 30, state rows seed*100 + t."""
    (folder / "images0").mkdir(parents=True)
    (folder / "images1").mkdir()
    for t in range(length):
        image = np.full((H, W, 3), 20 * t + 30, dtype=np.uint8)
        image[:, : W // 2, 0] = 200  # not uniform
        Image.fromarray(image).save(folder / "images0" / f"im_{t}.jpg", quality=95)
        Image.fromarray(255 - image).save(folder / "images1" / f"im_{t}.jpg", quality=95)
    full_state = seed * 100 + np.arange(length)[:, None] + np.linspace(0, 0.6, 7)[None]
    actions = (
        seed * 1000 + np.arange(n_actions if n_actions is not None else length - 1)[:, None] + np.zeros(7)
    )
    obs_dict = {
        "full_state": full_state,
        "state": full_state[:, :6],
        "qpos": np.zeros((length, 6)),
        "eef_transform": np.tile(np.eye(4), (length, 1, 1)),
        "time_stamp": [0.2 * t for t in range(length)],
    }
    with open(folder / "obs_dict.pkl", "wb") as file:
        pickle.dump(obs_dict, file, protocol=2)
    steps = (
        [{"actions": a, "policy_type": "VRTeleopPolicy"} for a in actions]
        if action_format == "dicts"
        else list(actions)
    )
    with open(folder / "policy_out.pkl", "wb") as file:
        pickle.dump(steps, file)
    (folder / "agent_data.pkl").write_bytes(b"\x80\x02cros_msgs\nNotImportable\n.")  # never to be read
    if lang is not None:
        (folder / "lang.txt").write_text(lang)
    return {"full_state": full_state, "actions": actions}


@pytest.fixture(scope="module")
def raw_tree(tmp_path_factory) -> dict:
    """The raw tree and what each good trajectory should become, in conversion order."""
    raw = tmp_path_factory.mktemp("bridge") / "bridge_raw"
    for dated in (OLD, NEW, LMDB):
        (raw / dated).mkdir(parents=True)
        (raw / dated / "collection_metadata.json").write_text("{}")
    good = {}
    lang = "put the pot in the sink\nmove the pot to the sink\nconfidence: 1\n"
    good[f"{OLD}/raw/traj_group0/traj0"] = (
        _write_trajectory(raw / OLD / "raw/traj_group0/traj0", 6, 1, lang),
        True,
        "put the pot in the sink",
    )
    good[f"{OLD}/raw/traj_group0/traj1"] = (
        _write_trajectory(raw / OLD / "raw/traj_group0/traj1", 5, 2, None, action_format="arrays"),
        True,
        "",
    )
    good[f"{NEW}/raw/traj_group0/traj2"] = (
        _write_trajectory(raw / NEW / "raw/traj_group0/traj2", 7, 3, "open the drawer\nconfidence: 0.9\n"),
        False,
        "open the drawer",
    )
    good[f"{NEW}/raw/traj_group0/traj10"] = (
        _write_trajectory(raw / NEW / "raw/traj_group0/traj10", 4, 4, "open the drawer\n"),
        False,
        "open the drawer",
    )
    # Broken ones.
    _write_trajectory(raw / NEW / "raw/traj_group1/traj0", 5, 5, "x")
    (raw / NEW / "raw/traj_group1/traj0/policy_out.pkl").unlink()
    _write_trajectory(raw / NEW / "raw/traj_group1/traj1", 5, 6, "x")
    (raw / NEW / "raw/traj_group1/traj1/images0/im_3.jpg").write_bytes(b"not a jpeg at all")
    _write_trajectory(raw / NEW / "raw/traj_group1/traj2", 5, 7, "x", n_actions=5)
    _write_trajectory(raw / NEW / "raw/traj_group1/traj3", 5, 8, "x")
    marker = raw.parent / "unpickled_code_ran"
    with open(raw / NEW / "raw/traj_group1/traj3/obs_dict.pkl", "wb") as file:
        pickle.dump({"full_state": np.zeros((5, 7)), "hook": _RunsCode(marker)}, file)
    _write_trajectory(raw / LMDB / "raw/traj_group0/traj0", 5, 9, "x")
    expected_skips = {
        f"{NEW}/raw/traj_group1/traj0": "missing_file",
        f"{NEW}/raw/traj_group1/traj1": "bad_image",
        f"{NEW}/raw/traj_group1/traj2": "count_mismatch",
        f"{NEW}/raw/traj_group1/traj3": "unsafe_pickle",
        LMDB: "lmdb_folder",
    }
    return {"raw": raw, "good": good, "skips": expected_skips, "marker": marker}


def _convert(raw_tree: dict, root: Path, **overrides) -> object:
    kwargs = {"raw_dir": raw_tree["raw"], "dataset": BridgeOutput("local/bridge_test", root), "workers": 0}
    kwargs.update(no_progress=True, **overrides)
    return convert(ConvertConfig(**kwargs))


def _content(root: Path) -> dict:
    """Everything a dataset holds, as comparable numpy arrays and lists."""
    dataset = LeRobotDataset("local/bridge_test", root=root)
    table = dataset.hf_dataset.with_format(None)
    images = np.stack([dataset[i]["observation.image"].numpy() for i in range(len(dataset))])
    return {
        "episode_index": np.asarray(table["episode_index"]),
        "frame_index": np.asarray(table["frame_index"]),
        "state": np.asarray(table["observation.state"]),
        "action": np.asarray(table["action"]),
        "pose_is_pad": np.asarray(table[POSE_IS_PAD]),
        "task": [dataset[i]["task"] for i in range(len(dataset))],
        "images": images,
        "sources": [json.loads(line) for line in (root / SOURCES_FILE).read_text().splitlines()],
    }


@pytest.fixture(scope="module")
def converted(raw_tree, tmp_path_factory) -> tuple[Path, object]:
    root = tmp_path_factory.mktemp("out") / "bridge"
    return root, _convert(raw_tree, root)


def test_finds_trajectories_in_natural_order_and_skips_lmdb(raw_tree):
    sources, skips = find_trajectories(raw_tree["raw"])
    names = [s.name for s in sources]
    assert names[:2] == list(raw_tree["good"])[:2]
    assert names.index(f"{NEW}/raw/traj_group0/traj2") < names.index(f"{NEW}/raw/traj_group0/traj10")
    assert [s.latency_shift for s in sources] == [True, True] + [False] * 6
    assert [(s.name, s.kind) for s in skips] == [(LMDB, "lmdb_folder")]
    # Any folder under the release works, down to one dated folder.
    assert [s.name for s in find_trajectories(raw_tree["raw"] / OLD)[0]] == [
        "raw/traj_group0/traj0",
        "raw/traj_group0/traj1",
    ]


def test_align_follows_the_tfds_builder():
    states, actions = np.arange(4)[:, None] * np.ones(7), 10 + np.arange(3)[:, None] * np.ones(7)
    observations, aligned_states, aligned_actions = align(["o0", "o1", "o2", "o3"], states, actions, False)
    assert list(observations) == ["o0", "o1", "o2", "o3"] and (aligned_states == states).all()
    assert (aligned_actions[:3] == actions).all() and (aligned_actions[3] == 0).all()
    observations, aligned_states, aligned_actions = align(["o0", "o1", "o2", "o3"], states, actions, True)
    assert list(observations) == ["o1", "o2", "o3"] and (aligned_states == states[1:]).all()
    assert (aligned_actions[:2] == actions[:2]).all() and (aligned_actions[2] == 0).all()


def test_instruction_is_the_first_line_without_confidence(tmp_path):
    path = tmp_path / "lang.txt"
    assert read_instruction(path) == ("", [])
    path.write_text("\npick up the cup \nput the cup down\nconfidence: 0.5\n")
    assert read_instruction(path) == ("pick up the cup", ["pick up the cup", "put the cup down"])


@pytest.mark.parametrize("protocol", range(pickle.HIGHEST_PROTOCOL + 1))
def test_restricted_unpickler_reads_numpy_and_refuses_the_rest(tmp_path, protocol):
    path = tmp_path / "obs_dict.pkl"
    value = {
        "full_state": np.random.rand(3, 7),
        "n": np.float64(2.5),
        "t": [1, 2.0, "a", (1,)],
        "i": np.int64(3),
    }
    path.write_bytes(pickle.dumps(value, protocol=protocol))
    loaded = load_pickle(path)
    assert (
        (loaded["full_state"] == value["full_state"]).all()
        and loaded["t"] == value["t"]
        and loaded["n"] == 2.5
    )
    marker = tmp_path / "ran"
    path.write_bytes(pickle.dumps({"x": _RunsCode(marker)}, protocol=protocol))
    with pytest.raises(TrajectorySkipped, match="system object") as caught:
        load_pickle(path)
    assert caught.value.kind == "unsafe_pickle" and not marker.exists()
    path.write_bytes(pickle.dumps({"x": Path("/tmp")}, protocol=protocol))
    with pytest.raises(TrajectorySkipped, match="Path"):
        load_pickle(path)


def test_good_trajectories_become_aligned_episodes(raw_tree, converted):
    root, summary = converted
    assert summary.episodes_saved == 4 and not summary.interrupted
    content = _content(root)
    for episode, (name, (raw, shifted, instruction)) in enumerate(raw_tree["good"].items()):
        rows = content["episode_index"] == episode
        length = len(raw["full_state"]) - shifted
        assert rows.sum() == length
        states, actions = content["state"][rows], content["action"][rows]
        np.testing.assert_allclose(states, raw["full_state"][shifted:], rtol=1e-6)
        np.testing.assert_allclose(actions[:-1], raw["actions"][: length - 1], rtol=1e-6)
        assert (actions[-1] == 0).all()
        assert {content["task"][i] for i in np.flatnonzero(rows)} == {instruction}
        # Frame t shows raw image t + shift (brightness 20 t + 30 in the right half, channel 1).
        brightness = content["images"][rows][:, 1, :, W // 2 :].mean(axis=(1, 2)) * 255
        np.testing.assert_allclose(brightness, 20 * (np.arange(length) + shifted) + 30, atol=3)
        assert content["sources"][episode]["path"] == name
        assert content["sources"][episode]["latency_shift"] == shifted
    assert not content["pose_is_pad"].any()
    assert content["images"].shape[1:] == (3, H, W)
    assert content["sources"][0]["instructions"] == ["put the pot in the sink", "move the pot to the sink"]


def test_bad_trajectories_are_skipped_and_listed(raw_tree, converted):
    root, summary = converted
    listed = {row["path"]: row for row in map(json.loads, (root / SKIPPED_FILE).read_text().splitlines())}
    assert {path: row["kind"] for path, row in listed.items()} == raw_tree["skips"]
    assert "policy_out.pkl" in listed[f"{NEW}/raw/traj_group1/traj0"]["reason"]
    assert "im_3.jpg does not decode" in listed[f"{NEW}/raw/traj_group1/traj1"]["reason"]
    assert "5 actions" in listed[f"{NEW}/raw/traj_group1/traj2"]["reason"]
    assert "posix.system" in listed[f"{NEW}/raw/traj_group1/traj3"]["reason"]
    assert not raw_tree["marker"].exists()
    report = summary.report()
    assert "Skipped 5" in report and "frames/s" in report and str(root / SKIPPED_FILE) in report


def test_rerun_has_nothing_to_do(raw_tree, converted):
    root, _ = converted
    before = _content(root)
    summary = _convert(raw_tree, root)
    assert summary.episodes_saved == 0 and summary.existing_episodes == 4 and len(summary.skips) == 5
    after = _content(root)
    assert after["sources"] == before["sources"] and (after["state"] == before["state"]).all()


def _assert_same(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for key, value in a.items():
        if isinstance(value, np.ndarray):
            np.testing.assert_array_equal(value, b[key], err_msg=key)
        else:
            assert value == b[key], key


@pytest.mark.parametrize("how", ["signal", "exception"])
def test_interrupted_then_resumed_equals_uninterrupted(raw_tree, converted, tmp_path, monkeypatch, how):
    """SIGINT during the second episode: it is finished first; an exception inside it: it is dropped."""
    add_frame = LeRobotDataset.add_frame
    frames_added: dict[int, int] = {}  # episodes saved so far -> frames added since

    def interrupting_add_frame(self, frame):
        frames_added[self.num_episodes] = frames_added.get(self.num_episodes, 0) + 1
        if self.num_episodes == 1 and frames_added[1] == 3:  # two frames of the second episode are buffered
            if how == "signal":
                os.kill(os.getpid(), signal.SIGINT)
            else:
                raise KeyboardInterrupt
        return add_frame(self, frame)

    root = tmp_path / "bridge"
    with monkeypatch.context() as patch:
        patch.setattr(LeRobotDataset, "add_frame", interrupting_add_frame)
        summary = _convert(raw_tree, root)
    assert summary.interrupted
    assert summary.episodes_saved == (2 if how == "signal" else 1)
    assert LeRobotDataset("local/bridge_test", root=root).num_episodes == summary.episodes_saved
    resumed = _convert(raw_tree, root)
    assert not resumed.interrupted and resumed.existing_episodes == summary.episodes_saved
    assert resumed.episodes_saved == 4 - summary.episodes_saved
    _assert_same(_content(root), _content(converted[0]))


def test_video_only_marks_the_pose_padding(raw_tree, tmp_path):
    root = tmp_path / "video"
    summary = _convert(raw_tree, root, video_only=True, image_size=16)
    assert summary.episodes_saved == 4
    content = _content(root)
    assert content["pose_is_pad"].all()
    assert not content["state"].any() and not content["action"].any()
    assert content["images"].shape[1:] == (3, 16, 16)
    assert content["task"][0] == "put the pot in the sink"
    with pytest.raises(DatasetMismatchError, match="video_only"):
        _convert(raw_tree, root, image_size=16)


def test_dataset_loads_with_pad_delta_timestamps(converted):
    root, _ = converted
    meta = LeRobotDataset("local/bridge_test", root=root).meta
    config = config_for_dataset(meta.features, latent_cache="off")  # LeRobot decodes the k+1 frames
    config.validate_features()
    delta_timestamps = resolve_delta_timestamps(config, meta)
    dataset = LeRobotDataset("local/bridge_test", root=root, delta_timestamps=delta_timestamps)
    item = dataset[0]
    steps = config.n_future_frames + 1
    assert item["observation.image"].shape == (steps, 3, H, W)
    assert item["observation.state"].shape == (steps, 7)
    assert item[POSE_IS_PAD].numel() == 1 and not item[POSE_IS_PAD].any()  # LeRobot gives (1,) as a scalar
    assert item["task"] == "put the pot in the sink"


def test_cli_with_workers_matches_in_process_reading(raw_tree, converted, tmp_path, capsys):
    root = tmp_path / "cli"
    code = main(["--raw_dir", str(raw_tree["raw"]), "--dataset.root", str(root),
                 "--dataset.repo_id", "local/bridge_test", "--workers", "2", "--no_progress"])  # fmt: skip
    assert code == 0
    assert "Done: 4 episodes" in capsys.readouterr().out
    _assert_same(_content(root), _content(converted[0]))


def test_max_trajectories_then_more(raw_tree, converted, tmp_path):
    root = tmp_path / "partial"
    assert _convert(raw_tree, root, max_trajectories=1).episodes_saved == 1
    assert _convert(raw_tree, root).episodes_saved == 3
    _assert_same(_content(root), _content(converted[0]))


def test_cli_errors_name_the_fix(raw_tree, tmp_path, capsys):
    assert main(["--raw_dir", str(tmp_path / "nowhere"), "--dataset.root", str(tmp_path / "x")]) == 2
    assert "is not a folder" in capsys.readouterr().err
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("mine")
    assert main(["--raw_dir", str(raw_tree["raw"]), "--dataset.root", str(tmp_path / "other"), "--no_progress"]) == 2
    assert "not a LeRobot dataset" in capsys.readouterr().err
    assert main(["--raw_dir", str(raw_tree["raw"]), "--camera", "depth_images0"]) == 2


@pytest.mark.filterwarnings("ignore:The video decoding and encoding capabilities of torchvision")
def test_encode_videos_writes_av1_that_loads(raw_tree, tmp_path):
    root = tmp_path / "av1"
    policy = (os.sched_getscheduler(0), os.sched_getparam(0)) if hasattr(os, "sched_getscheduler") else None
    summary = _convert(raw_tree, root, video_only=True, image_size=64, encode_videos=True, max_trajectories=2)
    assert summary.episodes_saved == 2
    if policy is not None:  # run as root, SVT-AV1 leaves the thread at SCHED_FIFO 99 (lerobot_pad.thread_priority)
        assert (os.sched_getscheduler(0), os.sched_getparam(0)) == policy
    dataset = LeRobotDataset("local/bridge_test", root=root, video_backend="pyav")
    assert dataset.meta.features["observation.image"]["dtype"] == "video"
    assert dataset.num_frames == 5 + 4 and dataset[8]["observation.image"].shape == (3, 64, 64)


_read_or_skip = bridge.read_or_skip


def _dying_read_or_skip(source, settings):
    """`read_or_skip` whose process dies on the third trajectory (module level: workers unpickle it)."""
    if source.name.endswith("traj_group0/traj2"):
        os._exit(1)
    return _read_or_skip(source, settings)


def test_a_dead_reader_process_stops_the_run_cleanly(raw_tree, converted, tmp_path, monkeypatch):
    root = tmp_path / "dead"
    with monkeypatch.context() as patch:
        patch.setattr(bridge.raw, "read_or_skip", _dying_read_or_skip)  # forked workers inherit it
        with pytest.raises(BridgeError, match="reader process died"):
            _convert(raw_tree, root, workers=1)
    assert LeRobotDataset("local/bridge_test", root=root).num_episodes <= 2  # what came back before
    _convert(raw_tree, root, workers=1)
    _assert_same(_content(root), _content(converted[0]))


def test_a_symlinked_release_is_followed_and_a_link_cycle_ends(raw_tree, tmp_path):
    """Data drives are often linked in; a link back up (a cycle) must not make the walk loop forever."""
    linked = tmp_path / "release"
    linked.mkdir()
    (linked / "drive").symlink_to(raw_tree["raw"], target_is_directory=True)
    (linked / "loop").symlink_to(linked, target_is_directory=True)  # a cycle
    direct = [s.name for s in find_trajectories(raw_tree["raw"])[0]]
    found = [s.name.removeprefix("drive/") for s in find_trajectories(linked)[0]]
    assert found == direct
