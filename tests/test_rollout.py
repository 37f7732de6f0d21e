"""Deploying PAD the way LeRobot 0.7 users do: `lerobot-rollout` on LeRobot's Meta-World sim robot.

A tiny checkpoint trained by lerobot-train on Meta-World-shaped demos (the collector's features, with the
39-d observation.environment_state PAD never reads) declares only what PAD reads, passes LeRobot's own
checkpoint validation against the sim robot, and drives it with `lerobot-rollout` for a few seconds
(`--inference.type=sync`). The rollout tests run on the LeRobot 0.7 line only: LeRobot 0.4.4 has no
lerobot-rollout (its deployment, lerobot-record --policy.path, is tests/test_own_robot.py's).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from lerobot_pad import PadPolicy
from lerobot_pad.compat import _module_exists
from lerobot_pad.loading import read_config

BIN = Path(sys.executable).parent
TASK = "button-press-topdown-v3"
INSTRUCTION = "Press the button from the top"
REPO_ID = "local/metaworld_like"
# LeRobot's sim robot names its camera like a real robot's, observation.images.<camera>; the collector
# writes lerobot/metaworld_mt50's observation.image.
# Plans of 48 actions, 0.6 s at Meta-World's 80 Hz: LeRobot's remote client counts the request's delay in
# action steps from the turnaround (0.1-0.25 s here) and the server refuses one longer than the chunk.
RENAME = {"observation.images.image": "observation.image"}
TINY = ["--policy.type=pad", "--policy.model_size=tiny", "--policy.depth=2", "--policy.hidden_size=32",
        "--policy.num_heads=2", "--policy.image_size=16", "--policy.num_inference_steps=2",
        "--policy.action_horizon=48", "--policy.n_action_steps=8", "--policy.device=cpu", "--policy.push_to_hub=false", "--num_workers=0",
        "--batch_size=4"]

needs_rollout = pytest.mark.skipif(
    not _module_exists("lerobot.rollout"),
    reason="lerobot-rollout is LeRobot 0.6+'s deployment; this line (0.4.4) deploys with lerobot-record",
)


def _env() -> dict[str, str]:
    env = dict(os.environ, HF_HUB_OFFLINE="1", WANDB_MODE="disabled", TOKENIZERS_PARALLELISM="false",
               OMP_NUM_THREADS="1", MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    env.pop("PYTEST_CURRENT_TEST", None)
    return env


def _run(cmd: list[str], cwd: Path, timeout: int = 600) -> subprocess.CompletedProcess:
    result = subprocess.run(cmd, check=False, cwd=cwd, env=_env(), capture_output=True, text=True, timeout=timeout)
    quiet = "\n".join(line for line in result.stderr.splitlines() if "running slower" not in line)  # one per tick
    assert result.returncode == 0, f"{' '.join(cmd)}\n--- stdout\n{result.stdout[-3000:]}\n--- stderr\n{quiet[-8000:]}"
    return result


def write_metaworld_like_dataset(root: Path, episodes: int = 2, length: int = 60, image_size: int = 16) -> Path:
    """Demos with the collector's features (lerobot-pad-collect-metaworld's, those of
    lerobot/metaworld_mt50: camera, 4-d state, 39-d environment state, 4-d action, reward, success, task
    id), their values generated: what the checkpoint declares is the point, not what it learned."""
    from lerobot_pad.datasets.metaworld.writer import metaworld_features
    from lerobot_pad.datasets.writing import write_generated
    from lerobot_pad.metaworld.tasks import TASK_NAME_TO_ID

    rng = np.random.default_rng(0)

    def frames(episode: int):
        for t in range(length):
            state = np.array([0.1 * np.sin(t / 5 + episode), 0.6, 0.15, 0.5], np.float32)
            yield {
                "observation.image": rng.integers(0, 255, (image_size, image_size, 3), dtype=np.uint8),
                "observation.state": state,
                "observation.environment_state": np.concatenate([state, np.zeros(35, np.float32)]),
                "action": rng.uniform(-1, 1, 4).astype(np.float32),
                "next.reward": np.zeros(1, np.float32),
                "next.success": np.zeros(1, bool),
                "task_id": np.array([TASK_NAME_TO_ID[TASK]], np.int16),
                "task": INSTRUCTION,
            }

    write_generated(root, REPO_ID, 80, metaworld_features(image_size), episodes, frames)
    return root


@pytest.fixture(scope="module")
def demos(tmp_path_factory) -> Path:
    return write_metaworld_like_dataset(tmp_path_factory.mktemp("data") / "metaworld_like")


@pytest.fixture(scope="module")
def checkpoint(demos, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("train") / "run"
    _run([str(BIN / "lerobot-train"), *TINY, f"--dataset.repo_id={REPO_ID}", f"--dataset.root={demos}",
          "--steps=2", "--save_freq=2", f"--output_dir={out}"], cwd=tmp_path_factory.mktemp("cwd"))
    return out / "checkpoints" / "last" / "pretrained_model"


def _with_environment_state(checkpoint: Path, folder: Path) -> Path:
    """A copy of `checkpoint` as lerobot_policy_pad <= 0.5.0 wrote it: every dataset feature declared."""
    import shutil

    shutil.copytree(checkpoint, folder)
    config = json.loads((folder / "config.json").read_text())
    config["input_features"]["observation.environment_state"] = {"type": "ENV", "shape": [39]}
    (folder / "config.json").write_text(json.dumps(config, indent=4))
    return folder


# --- 1. the checkpoint declares what PAD reads --------------------------------------------------------
def test_the_checkpoint_declares_only_the_features_pad_reads(checkpoint, demos):
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    assert "observation.environment_state" in LeRobotDatasetMetadata(REPO_ID, root=demos).features
    declared = json.loads((checkpoint / "config.json").read_text())["input_features"]
    assert set(declared) == {"observation.image", "observation.state"}
    # The saved preprocessor normalises what the policy reads, as before.
    policy = PadPolicy.from_pretrained(checkpoint)
    assert set(policy.config.input_features) == {"observation.image", "observation.state"}


def test_an_older_checkpoint_declaring_the_environment_state_still_loads(checkpoint, tmp_path):
    old = _with_environment_state(checkpoint, tmp_path / "old")
    config = read_config(old)
    assert set(config.input_features) == {"observation.image", "observation.state"}
    policy = PadPolicy.from_pretrained(old)
    assert int(policy.optimizer_steps) == 2 and policy.config.cameras == ["observation.image"]


def test_a_depth_image_that_is_no_extra_modality_is_not_declared():
    from conftest import tiny_config
    from lerobot.configs.types import FeatureType, PolicyFeature

    from lerobot_pad.features import DEPTH

    inputs = {"observation.image": PolicyFeature(FeatureType.VISUAL, (3, 24, 24)),
              DEPTH: PolicyFeature(FeatureType.VISUAL, (3, 24, 24)),
              "observation.state": PolicyFeature(FeatureType.STATE, (4,))}
    assert set(tiny_config(input_features=inputs).input_features) == {"observation.image", "observation.state"}
    with_depth = tiny_config(input_features=inputs, extra_feature=DEPTH, extra_size=16, extra_patch_size=8)
    assert set(with_depth.input_features) == {"observation.image", "observation.state", DEPTH}


def _sim_robot():
    from lerobot.robots import make_robot_from_config
    from lerobot.robots.sim_robot import SimRobotConfig

    from lerobot_pad.compat import MetaworldEnvConfig

    return make_robot_from_config(SimRobotConfig(env=MetaworldEnvConfig(task=TASK)))


@needs_rollout
def test_lerobots_checkpoint_validation_admits_it_on_the_sim_robot(checkpoint, tmp_path):
    """lerobot-rollout's own check (lerobot.envs.validate_checkpoint, with the env's processors), for the
    new checkpoint and for an older one that declared observation.environment_state."""
    from lerobot.envs import make_env_pre_post_processors, validate_checkpoint

    robot = _sim_robot()
    try:
        for folder in (checkpoint, _with_environment_state(checkpoint, tmp_path / "old")):
            config = read_config(folder)
            env_pre, env_post = make_env_pre_post_processors(robot.config.env, config)
            validate_checkpoint(robot.descriptor, config, RENAME, env_preprocessor=env_pre, env_postprocessor=env_post)
            # The check is real: without the camera's rename it refuses the checkpoint.
            with pytest.raises(ValueError, match="missing from the simulator.*observation.image"):
                validate_checkpoint(robot.descriptor, config, {}, env_preprocessor=env_pre, env_postprocessor=env_post)
    finally:
        robot.disconnect()


# --- 2. lerobot-rollout, sync -------------------------------------------------------------------------
def rollout_command(checkpoint: Path, inference: list[str], duration: float = 3) -> list[str]:
    """lerobot-rollout on LeRobot's Meta-World sim robot, as docs/own_robot.md gives it."""
    return [str(BIN / "lerobot-rollout"), "--robot.type=sim", "--robot.env.type=metaworld", f"--robot.env.task={TASK}",
            f"--policy.path={checkpoint}", "--policy.device=cpu", "--strategy.type=base", f"--duration={duration}",
            "--fps=80", f"--task={INSTRUCTION}", f"--rename_map={json.dumps(RENAME)}", *inference]


def cadence(log: str) -> dict[str, float]:
    """Figures of lerobot-rollout's cadence summary (its last "Cadence summary" block)."""
    import re

    block = log[log.rindex("Cadence summary"):]
    ticks = re.search(r"(\d+) ticks, (\d+) judged", block)
    hz = re.search(r"effective cadence: ([\d.]+) Hz", block)
    sent = re.search(r"send +mean +[\d.]+ ms .*?(\d+) calls", block)
    return {"ticks": int(ticks.group(1)), "hz": float(hz.group(1)), "sent": int(sent.group(1)) if sent else 0}


@needs_rollout
def test_lerobot_rollout_sync_drives_the_sim_robot(checkpoint, tmp_path):
    result = _run(rollout_command(checkpoint, ["--inference.type=sync"]), cwd=tmp_path)
    log = result.stdout + result.stderr
    assert "Rollout finished" in log and "Traceback" not in log
    summary = cadence(log)
    assert summary["ticks"] >= 2 and summary["hz"] > 0 and summary["sent"] >= 2  # PAD's actions reached the sim
    assert "infer" in log[log.rindex("Cadence summary"):]


# --- 3. lerobot-rollout, RTC --------------------------------------------------------------------------
@needs_rollout
def test_lerobot_rollout_rtc_continues_the_committed_actions(checkpoint, tmp_path):
    # queue_threshold: ask for the next plan as soon as one arrives (the loop, slowed by the sim, would not
    # use up 48 actions in 3 s)
    result = _run(rollout_command(checkpoint, ["--inference.type=rtc", "--inference.rtc.execution_horizon=8",
                                               "--inference.queue_threshold=48"]),
                  cwd=tmp_path)
    log = result.stdout + result.stderr
    assert "Rollout finished" in log and "Fatal error in RTC thread" not in log and "Traceback" not in log
    # PAD's plans after the first continued the previous plan's left-over actions (predict_action_chunk's RTC)
    assert "PAD RTC: a plan of 48 actions continues" in log
    assert cadence(log)["sent"] >= 2


# --- 4. remote: lerobot-policy-server serves the checkpoint, lerobot-rollout drives the sim through it --
SEMANTICS = "metaworld-delta-v1"  # LeRobot's Meta-World sim descriptor's convention
needs_remote = pytest.mark.skipif(
    not (_module_exists("zenoh") and _module_exists("msgpack")),
    reason="LeRobot 0.7's remote inference needs its [remote] extra (eclipse-zenoh, msgpack)",
)


def served_features() -> tuple[str, str]:
    """lerobot-policy-server's --features and --action_feature for a PAD checkpoint of Meta-World demos on
    LeRobot's sim robot: the inputs PAD reads under the checkpoint's names, with the sim descriptor's shapes,
    component names and semantics (the rollout checks each against the robot after its --rename_map)."""
    camera = {"name": "observation.image", "shape": [480, 480, 3], "dtype": "uint8", "kind": "rgb", "semantics": SEMANTICS}
    state = {"name": "observation.state", "shape": [4], "dtype": "float32", "semantics": SEMANTICS,
             "names": ["eef.x", "eef.y", "eef.z", "gripper.opening"]}
    action = {"name": "action", "shape": [4], "dtype": "float32", "semantics": SEMANTICS,
              "names": ["eef.delta.x", "eef.delta.y", "eef.delta.z", "gripper.command"]}
    return json.dumps([camera, state]), json.dumps(action)


def server_command(checkpoint: Path, endpoint: str) -> list[str]:
    features, action = served_features()
    return [str(BIN / "lerobot-policy-server"), "--deployment=pad_metaworld", f"--model.repo_or_path={checkpoint}",
            "--model.device=cpu", f"--semantics={SEMANTICS}", "--robot_type=sawyer", "--execution.action_fps=80",
            "--execution.warmup_calls=1", f"--features={features}", f"--action_feature={action}",
            f"--zenoh.listen_endpoints={json.dumps([endpoint])}"]


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@needs_rollout
@needs_remote
def test_lerobot_rollout_remote_through_lerobot_policy_server_on_loopback(checkpoint, tmp_path):
    import time

    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    log = tmp_path / "server.log"
    with log.open("w") as out:
        server = subprocess.Popen(server_command(checkpoint, endpoint), cwd=tmp_path, env=_env(), stdout=out,
                                  stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 300
        while "awaiting one client" not in log.read_text():
            assert server.poll() is None, f"lerobot-policy-server exited:\n{log.read_text()[-5000:]}"
            assert time.monotonic() < deadline, f"lerobot-policy-server not ready:\n{log.read_text()[-5000:]}"
            time.sleep(1)
        assert "modes=chunk" in log.read_text()  # the plugin was found and PAD warmed up
        result = _run([str(BIN / "lerobot-rollout"), "--robot.type=sim", "--robot.env.type=metaworld",
                       f"--robot.env.task={TASK}", "--strategy.type=base", "--duration=3", "--fps=80",
                       "--inference.type=remote", "--inference.deployment=pad_metaworld",
                       f"--inference.semantics={SEMANTICS}", f"--inference.endpoint={endpoint}", f"--task={INSTRUCTION}",
                       f"--rename_map={json.dumps(RENAME)}"], cwd=tmp_path)
        rollout_log = result.stdout + result.stderr
        assert "Remote rollout admitted: deployment=pad_metaworld" in rollout_log and "Rollout finished" in rollout_log
        assert cadence(rollout_log)["sent"] >= 2  # the server's actions reached the sim
    finally:
        server.terminate()
        server.wait(timeout=60)
    assert "Session admitted" in log.read_text() and "Session released" in log.read_text()
