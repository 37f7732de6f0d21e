"""The shift experiment (lerobot_pad_lab.video_shift), declared before it runs: one split per target
domain with "shift" in its name, robot demos in the source scene only, video and ceiling demos in each
target, the runs at the comparison's winners (none without them), and the declaration's numbers in
docs/experiments/video_shift.md."""

from __future__ import annotations

from pathlib import Path

import pytest

from lerobot_pad.metaworld.scene import SCENES
from lerobot_pad_lab import video_shift as vs
from lerobot_pad_lab.protocol import HELDOUT, Budget

WINNERS = {"pad": "pad_32", "diffusion": "dp_48", "act": "act_48"}
DOC = Path(__file__).resolve().parents[2] / "docs" / "experiments" / "video_shift.md"


def test_one_split_per_target_domain_each_a_shift_in_a_scene_of_its_own():
    assert all("shift" in split.name for split in vs.SHIFT_SPLITS.values())
    scenes = [split.scene for split in vs.TARGETS]
    assert len(set(scenes)) == len(scenes) and set(scenes) <= set(SCENES) and vs.SOURCE_SCENE not in scenes
    assert vs.SOURCE.scene == vs.SOURCE_SCENE == "fast"
    assert vs.SHIFT_SPLITS[vs.GOAL_SPLIT].scene == "fast_recolored"
    for split in vs.SHIFT_SPLITS.values():  # the held-out tasks and their episodes, 5 training seeds
        assert (split.tasks, split.eval_seed, split.train_seeds) == (HELDOUT.tasks, HELDOUT.eval_seed, (1, 2, 3, 4, 5))


def test_the_runs_wait_for_every_winner():
    with pytest.raises(KeyError, match="no winner yet for act: the shift runs wait for the comparison's winners"):
        vs.shift_runs({"pad": "pad_32", "diffusion": "dp_48"}, Budget())
    with pytest.raises(KeyError, match="act has no configuration 'act_7'"):
        vs.shift_runs({**WINNERS, "act": "act_7"}, Budget())


def test_the_runs():
    runs = vs.shift_runs(WINNERS, Budget())
    per_seed = len(vs.ROBOT_ONLY) + 5 * len(vs.TARGETS)
    assert len(runs) == per_seed * len(vs.TRAIN_SEEDS)
    assert [r.run.seed for r in runs] == [s for s in vs.TRAIN_SEEDS for _ in range(per_seed)]  # seed-major
    for shift in runs:
        run = shift.run
        assert shift.side == {"pad": 32, "diffusion": 48, "act": 48}[run.method]  # the winner's frames
        assert run.dataset.endswith(f"_{shift.side}")
        if run.config in vs.ROBOT_ONLY:  # trained once on the source demos, evaluated in every domain
            assert run.split is vs.SOURCE and run.dataset == f"shift_source_robot_{shift.side}"
            assert shift.evaluated_in == (vs.SOURCE, *vs.TARGETS)
        elif run.config.endswith("_ceiling"):  # the same demos, rendered in the target
            assert run.method in ("pad", "act") and run.dataset == f"{run.split.name}_ceiling_{shift.side}"
            assert shift.evaluated_in == (run.split,)
        elif run.config == "pad_cotrain":
            assert run.dataset == f"{run.split.name}_mix_32" and not run.video_only
            assert shift.evaluated_in == (run.split,)
        elif run.config == "pad_video":  # a pretraining on the target's video alone, never evaluated in the env
            assert run.video_only and run.marks == (vs.PRETRAIN_MINUTES,) and shift.evaluated_in == ()
        else:
            assert run.config == "pad_pretrain_adapt"
            assert run.start.config == "pad_video" and (run.start.split, run.start.seed) == (run.split, run.seed)
            assert run.dataset == "shift_source_robot_32" and runs.index(shift) > [r.run for r in runs].index(run.start)
            assert run.marks == (20.0, 40.0)
    configs = {(r.run.split.name, r.run.config) for r in runs}
    for split in vs.TARGETS:
        assert {c for s, c in configs if s == split.name} == {"pad_cotrain", "pad_video", "pad_pretrain_adapt",
                                                              "pad_ceiling", "act_ceiling"}


def test_the_data_robot_demos_in_the_source_only_video_from_other_seeds():
    colors = vs.SHIFT_SPLITS[vs.GOAL_SPLIT]

    def flag(flags: list[str], name: str) -> str:
        return flags[flags.index(name) + 1]

    robot, video, ceiling, test = (vs.collect_flags(kind, colors, 32) for kind in ("robot", "video", "ceiling", "test"))
    assert flag(robot, "--scene") == "fast" and flag(robot, "--episodes_per_task") == "3" and flag(robot, "--seed") == "0"
    assert flag(video, "--scene") == flag(ceiling, "--scene") == flag(test, "--scene") == "fast_recolored"
    assert flag(video, "--episodes_per_task") == "20"
    assert flag(ceiling, "--seed") == flag(robot, "--seed")  # the same episodes in the target's pictures
    assert len({flag(f, "--seed") for f in (robot, video, test)}) == 3
    assert vs.data_folder("robot", colors, 32) == vs.data_folder("robot", vs.SOURCE, 32)
    folders = {vs.data_folder(kind, split, 32) for kind in ("video", "ceiling", "test", "mix") for split in vs.TARGETS}
    assert len(folders) == 4 * len(vs.TARGETS)
    with pytest.raises(ValueError, match="unknown data 'demos'"):
        vs.data_folder("demos", colors, 32)
    mix = vs.mix_flags(colors, 32, Path("/data"))
    assert flag(mix, "--robot").startswith("/data/shift_source_robot_32=")
    assert flag(mix, "--video").startswith("/data/shift_colors_video_32=") and flag(mix, "--robot_fraction") == "0.7"
    assert "--video_in_another_scene" in mix


def test_the_declaration_states_what_the_code_declares():
    text = DOC.read_text()
    for split in vs.SHIFT_SPLITS.values():
        assert f"`{split.name}`" in text and f"`{split.scene}`" in text
    assert "3 per task" in text and "20 demos per task" in text and "collector seed 1" in text
    assert "70:30" in text and "1.5" in text and "p < 0.05" in text
    assert "winners.json" in text
    for picture in (f"domain_{split.scene}.png" for split in vs.SHIFT_SPLITS.values()):
        assert picture in text and (DOC.parents[1] / "images" / picture).is_file()
