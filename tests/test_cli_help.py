"""Every console script answers --help without importing LeRobot or torch (seconds, not a minute),
and lists its own flags."""

from __future__ import annotations

import subprocess
import sys
from importlib.metadata import distribution
from pathlib import Path

import pytest

# the plugin's console scripts and the lab's beside it (lab/: lerobot-pad-train, -benchmark, -recipe)
SCRIPTS = {e.name: e.value for dist in ("lerobot_policy_pad", "lerobot_pad_lab")
           for e in distribution(dist).entry_points if e.group == "console_scripts"}

PROBE = """
import sys
sys.argv = [{name!r}, "--help"]
from {module} import {function} as main
try:
    main()
except SystemExit as end:
    assert end.code in (0, None), end.code
heavy = sorted(m for m in ("torch", "lerobot", "mujoco", "transformers") if m in sys.modules)
print("HEAVY=" + ",".join(heavy))
"""


@pytest.mark.parametrize("name", sorted(SCRIPTS))
def test_help_needs_neither_lerobot_nor_torch(name):
    module, function = SCRIPTS[name].split(":")
    result = subprocess.run([sys.executable, "-c", PROBE.format(name=name, module=module, function=function)],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr[-3000:]
    assert result.stdout.strip().endswith("HEAVY="), result.stdout[-500:]
    assert "usage" in result.stdout.lower() or "--" in result.stdout


def test_the_wrappers_list_their_own_flags():
    for name, flag in (("lerobot-pad-eval", "--episode_log"), ("lerobot-pad-eval", "--max_episodes_rendered"),
                       ("lerobot-pad-train", "--checkpoint_cpu_minutes"), ("lerobot-pad-cache-latents", "--batch_size")):
        out = subprocess.run([str(Path(sys.executable).with_name(name)), "--help"], capture_output=True, text=True,
                             timeout=120).stdout
        assert flag in out and "--help` lists them" in out, (name, out[-500:])


def test_the_offline_tools_take_lerobots_flag_names():
    """--policy.path / --dataset.root / --dataset.repo_id, as lerobot-train and lerobot-eval name them."""
    from lerobot_pad.cli import evaluate_dataset, imagine

    for parser in (imagine._parser(), evaluate_dataset._parser()):
        args = parser.parse_args(["--policy.path=ckpt", "--dataset.root=data", "--dataset.repo_id=me/d",
                                  "--policy.num_inference_steps=3"])
        assert (str(args.checkpoint), str(args.dataset_root), args.repo_id) == ("ckpt", "data", "me/d")
        assert args.num_inference_steps == 3


def test_episodes_are_given_as_lerobot_takes_them(capsys):
    """--dataset.episodes="[0,3,5]", lerobot-train's format; anything else: an error showing it."""
    from lerobot_pad.cli import evaluate_dataset

    parser = evaluate_dataset._parser()
    required = ["--policy.path=ckpt", "--dataset.root=data"]
    assert parser.parse_args([*required, "--dataset.episodes=[0,3,5]"]).episodes == [0, 3, 5]
    assert parser.parse_args([*required, "--dataset.episodes", "[ 1, 2 ]"]).episodes == [1, 2]
    assert parser.parse_args(required).episodes is None
    for bad in ("1", "0 3", "[]", "[0,-1]", "[0.5]", "[true]", '["a"]'):
        with pytest.raises(SystemExit) as end:
            parser.parse_args([*required, f"--dataset.episodes={bad}"])
        assert end.value.code == 2
        assert '--dataset.episodes="[0,3,5]"' in capsys.readouterr().err


@pytest.mark.parametrize(("module", "argv", "new"), [
    ("collect_metaworld", ["--root", "x", "--tasks", "easy"], "--dataset.root"),
    ("collect_metaworld", ["--tasks", "easy", "--repo_id=me/d"], "--dataset.repo_id"),
    ("convert_bridge", ["--raw_dir", "raw", "--root", "x"], "--dataset.root"),
    ("mix_datasets", ["--robot", "r", "--video", "v", "--root", "x", "--repo_id", "me/d"], "--dataset.root"),
    ("make_toy_dataset", ["--dataset.root", "x", "--episodes", "3"], "--dataset.num_episodes"),
    ("imagine", ["--checkpoint", "ckpt", "--env.task=reach-v3"], "--policy.path"),
    ("imagine", ["--policy.path=ckpt", "--env.task=reach-v3", "--n_episodes", "2"], "--eval.n_episodes"),
    ("imagine", ["--policy.path=ckpt", "--env.task=reach-v3", "--device=cuda"], "--policy.device"),
    ("evaluate_dataset", ["--policy.path=ckpt", "--dataset_root", "data"], "--dataset.root"),
    ("evaluate_dataset", ["--policy.path=ckpt", "--dataset.root=d", "--episodes", "1", "2"], "--dataset.episodes"),
    ("evaluate_dataset", ["--policy.path=ckpt", "--dataset.root=d", "--solver=ddim"], "--policy.solver"),
    ("eval_suite", ["run", "--policy.path=ckpt", "--tasks=easy", "--n_episodes", "3"], "--eval.n_episodes"),
    ("eval_suite", ["run", "--policy.path=ckpt", "--tasks=easy", "--batch_size=2"], "--eval.batch_size"),
    ("controller_oracle", ["--episodes", "3"], "--eval.n_episodes"),
    ("import_checkpoint", ["--format", "dit", "--checkpoint", "c.pt", "--output", "out"], "--output_dir"),
])
def test_an_old_flag_name_is_refused_with_the_new_one(module, argv, new, capsys):
    """Every lerobot-pad command spells a concept as LeRobot does; the old spelling says which one that is."""
    import importlib

    main = importlib.import_module(f"lerobot_pad.cli.{module}").main
    with pytest.raises(SystemExit) as end:
        main(argv)
    assert end.value.code == 2
    error = capsys.readouterr().err
    assert f"is now {new} " in error, error


def test_a_switch_is_written_either_way():
    """`--depth` or `--depth=true` / `--depth=false`, as LeRobot's draccus flags take a bool."""
    import draccus

    from lerobot_pad.datasets.metaworld import CollectConfig

    def parse(args: list[str]) -> CollectConfig:
        return draccus.parse(CollectConfig, args=args)

    assert parse(["--tasks", "easy"]).depth is False
    assert parse(["--tasks", "easy", "--depth"]).depth is True
    assert parse(["--tasks", "easy", "--depth=true", "--no_progress=false"]).depth is True
    assert parse(["--tasks", "easy", "--depth=False"]).depth is False
    assert parse(["--tasks", "easy", "--depth", "--dataset.root", "x"]).dataset.root == Path("x")
    with pytest.raises(draccus.utils.DecodingError, match="Couldn't parse 'maybe' into a bool"):
        parse(["--tasks", "easy", "--depth=maybe"])


def test_the_dataset_tools_take_their_documented_flags():
    """The dataclass is the command line: `--flag value` and `--flag=value`, LeRobot's --dataset.* names, the
    output dataset's default repo id kept when only its folder is given."""
    import draccus

    from lerobot_pad.datasets.bridge import ConvertConfig
    from lerobot_pad.datasets.metaworld import CollectConfig
    from lerobot_pad.metaworld.constants import DEFAULT_REPO_ID

    cfg = draccus.parse(CollectConfig, args=["--tasks", "easy", "--episodes_per_task", "50", "--dataset.root=data/mw",
                                             "--image_size", "64", "--scene=fast", "--no_progress"])
    assert (cfg.tasks, cfg.episodes_per_task, cfg.dataset.root, cfg.dataset.repo_id) == (
        "easy", 50, Path("data/mw"), DEFAULT_REPO_ID)
    assert cfg.recording.image_size == 64 and cfg.recording.scene == "fast" and cfg.no_progress
    cfg = draccus.parse(ConvertConfig, args=["--raw_dir", "raw", "--dataset.repo_id", "me/b", "--video_only"])
    assert (cfg.raw_dir, cfg.dataset.repo_id, cfg.dataset.root, cfg.video_only) == (Path("raw"), "me/b", None, True)
