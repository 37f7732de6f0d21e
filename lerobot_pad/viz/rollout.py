"""What PAD imagines while it acts: rollouts in LeRobot's Meta-World env with the imagined futures.

    lerobot-pad-imagine --policy.path=outputs/train/pad/checkpoints/last/pretrained_model \\
        --env.task=reach-v3 --eval.n_episodes=1 --max_steps 200 --output_dir outputs/imagined

Each episode is run by lerobot-eval's own `rollout()` (lerobot.scripts.lerobot_eval), with the env, policy
and processors built the way `lerobot-eval` builds them (make_env, make_policy, the checkpoint's saved
processors, make_env_pre_post_processors), so the policy sees exactly what it sees under lerobot-eval;
with the same --seed, episode i starts from the same state as lerobot-eval's episode i. The pictures are
taken without touching that path: the env preprocessor passed to rollout() is LeRobot's, wrapped so that
the camera image it returns (the env frame the policy is given) is also copied at tile size; rollout()'s
`render_callback`, called after every step, pairs that frame with `policy.last_prediction`, the joint
prediction of the latest replan. No extra `env.render()` (on a CPU it costs as much as the env step).
Written per task, under `<output_dir>/<task>/`:

- `episode_0000.mp4`: one frame per env step, the env frame the policy acted on beside the k imagined
  future frames of the latest prediction (held until the next replan);
- `episode_0000_step_00012.png`, one per replan: the current frame and the k imagined frames, below them
  the frames the env actually reached `frame_interval`, 2x, ... steps later (grey where the episode ended
  first; Meta-World datasets record every env step, so one dataset frame is one env step).

lerobot-eval's own videos cannot carry these frames: they are `env.render()` images taken inside
`eval_policy`, which gives the policy no way to add to them.
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch
from torch import Tensor

from lerobot_pad.loading import make_processors
from lerobot_pad.model.image_encoders import side_by_side
from lerobot_pad.viz.drawing import GREY, imagination_grid, save_mp4, save_png, to_uint8

if TYPE_CHECKING:
    from lerobot_pad.modeling_pad import PadPolicy

logger = logging.getLogger(__name__)

DEFAULT_SEED = 1000  # lerobot-eval's default --seed: episode i gets seed 1000 + i there too
DEFAULT_FPS = 20  # lerobot-eval writes Meta-World videos at the env's 80 fps; imagined tiles flicker at that
DEFAULT_TILE = 128


class RolloutSettingsError(ValueError):
    """A setting of imagine_rollout that cannot work, with a message saying which and why."""


@dataclass
class RolloutEpisode:
    """One imagined rollout: where it ran, how it ended and what was written."""

    task: str
    episode: int
    seed: int
    success: bool
    steps: int
    sum_reward: float
    replans: int
    video: Path
    grids: list[Path] = field(default_factory=list)

    def summary(self) -> str:
        return (
            f"{self.task} episode {self.episode} (seed {self.seed}): success={self.success}, "
            f"steps={self.steps}, sum_reward={self.sum_reward:.2f}, {self.replans} replans -> {self.video}"
        )


def _as_tensor(images: np.ndarray) -> Tensor:
    """(N, H, W, 3) uint8 -> (N, 3, H, W) float in [0, 1]."""
    return torch.from_numpy(np.ascontiguousarray(images)).permute(0, 3, 1, 2).float() / 255


class ImaginationRecorder:
    """Records one rollout of lerobot-eval's rollout(): `tap(env_preprocessor)` is passed as its env
    preprocessor, the recorder itself as its `render_callback` (called after env.reset() and after every
    env.step(), without rendering here).

    The tap sees the observation of step t on its way to the policy; the callback after step t pairs that
    frame with `policy.last_prediction` (a new object at every replan). Frames are kept at tile size: the
    env frames for the video and the true-future row, the imagined tiles once per replan. PNG grids are
    written as soon as their true future frames exist, the rest by `finish()`.
    """

    def __init__(self, policy: PadPolicy, output_dir: Path, episode: int, tile: int):
        self.policy = policy
        self.output_dir = output_dir
        self.episode = episode
        self.tile = tile
        self.k = policy.config.n_future_frames
        self.interval = policy.config.frame_interval
        self.frames: list[np.ndarray] = []  # (tile, tile, 3): the env frame the policy acted on, per step
        self.imagined: list[np.ndarray] = []  # (k, tile, tile, 3) per replan
        self.replan_steps: list[int] = []
        self.plan_of_step: list[int] = []  # index into `imagined` in effect at each step (-1: none yet)
        self.grids: list[Path] = []
        self._seen = policy.last_prediction  # left from an earlier episode: not this episode's
        self._pending: np.ndarray | None = None
        self._written = 0  # replans whose grid is written

    def tap(self, env_preprocessor: Callable[[dict], dict]) -> Callable[[dict], dict]:
        """`env_preprocessor` unchanged, except that the recorder sees what it returns."""

        def preprocess(observation: dict) -> dict:
            observation = env_preprocessor(observation)
            self.observe(observation)
            return observation

        return preprocess

    def observe(self, observation: dict) -> None:
        config = self.policy.config
        keys = [k for k in config.predicted_camera_keys if k in observation]
        if not keys:  # a camera the policy's preprocessor renames
            keys = [k for k in observation if k.startswith("observation.image")][:1]
            if not keys:
                raise RolloutSettingsError(f"The env gives no camera image: {sorted(observation)}.")
        size = self.policy.encoders.image.size  # the predicted cameras side by side, as the model imagines them
        frame = side_by_side([observation[k][:1] for k in keys], size)  # (1, 3, S, P*S) in [0, 1]: read only
        self._pending = to_uint8(frame, self.tile)[0]

    def __call__(self, env: object) -> None:
        if self._pending is not None:  # the policy has acted on it: this step's prediction is there
            self._record_step(self._pending)
            self._pending = None

    def _record_step(self, frame: np.ndarray) -> None:
        step = len(self.frames)
        self.frames.append(frame)
        prediction = self.policy.last_prediction
        if prediction is not None and prediction is not self._seen:
            self._seen = prediction
            self.imagined.append(to_uint8(self.policy.decode_frames(prediction)[0], self.tile))
            self.replan_steps.append(step)
        self.plan_of_step.append(len(self.imagined) - 1)
        self._write_grids(final=False)

    def _write_grids(self, final: bool) -> None:
        while self._written < len(self.replan_steps):
            step = self.replan_steps[self._written]
            future = [step + j * self.interval for j in range(1, self.k + 1)]
            if not final and future[-1] >= len(self.frames):
                return  # the true futures of this replan are not there yet
            valid = torch.tensor([t < len(self.frames) for t in future])
            blank = np.full((self.tile, self.tile, 3), GREY, np.uint8)
            truth = np.stack([self.frames[t] if t < len(self.frames) else blank for t in future])
            current = _as_tensor(self.frames[step][None])[0]
            imagined = _as_tensor(self.imagined[self._written])
            grid = imagination_grid(current, imagined, _as_tensor(truth), valid, tile=self.tile)
            path = self.output_dir / f"episode_{self.episode:04d}_step_{step:05d}.png"
            self.grids.append(save_png(grid, path))
            self._written += 1

    def finish(self) -> list[Path]:
        """Writes the grids whose futures ran past the end of the episode; returns all grids."""
        self._write_grids(final=True)
        return self.grids

    def video_frames(self) -> Sequence[np.ndarray]:
        return _VideoFrames(self)


class _VideoFrames(Sequence):
    """The video's frames, composed when the writer asks for them (not all held in memory at once)."""

    def __init__(self, recorder: ImaginationRecorder):
        self.r = recorder

    def __len__(self) -> int:
        return len(self.r.frames)

    def __getitem__(self, index: int) -> np.ndarray:
        if not -len(self) <= index < len(self):
            raise IndexError(index)
        r = self.r
        plan = r.plan_of_step[index]
        imagined = r.imagined[plan] if plan >= 0 else np.full((r.k, r.tile, r.tile, 3), GREY, np.uint8)
        return imagination_grid(_as_tensor(r.frames[index][None])[0], _as_tensor(imagined), tile=r.tile)


def imagine_rollout(
    checkpoint: str | Path,
    task: str,
    n_episodes: int = 1,
    output_dir: str | Path = "outputs/imagined",
    seed: int = DEFAULT_SEED,
    max_steps: int | None = None,
    num_inference_steps: int | None = None,
    device: str = "cpu",
    tile: int = DEFAULT_TILE,
    fps: int = DEFAULT_FPS,
    scene: str = "default",
    image_size: int | None = None,
) -> list[RolloutEpisode]:
    """Runs a PAD checkpoint in LeRobot's Meta-World env and writes what it imagines (see the module docstring).

    Args:
        checkpoint: A PAD pretrained_model folder (or Hub id).
        task: Meta-World task(s) as `lerobot-eval --env.task` takes them: "reach-v3", a comma-separated
            list or a difficulty group (or "all"); `n_episodes` run for each task, one after the other.
        seed: Episode i of each task is reset with seed + i (lerobot-eval's seeding; its default 1000).
        max_steps: Cut episodes after this many steps (default: the env's limit, 500).
        num_inference_steps: DDIM steps per prediction (default: the checkpoint's).
        tile: Side in pixels of every picture in the video and the grids.
        scene: The env's scene, as `lerobot-pad-eval --scene` renders it: the one the demos were recorded in
            (lerobot_pad.metaworld.scene).
        image_size: The env's camera frames resized to this side as the demos were stored, as
            `lerobot-pad-eval --image_size` gives them (None: the env's 480x480;
            lerobot_pad.evaluation.camera_size).

    Returns:
        Per episode: success (as lerobot-eval counts it), steps, sum of rewards, replans, written files.
    """
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.envs.factory import make_env, make_env_pre_post_processors
    from lerobot.envs.utils import close_envs
    from lerobot.policies.factory import make_policy
    from lerobot.utils.random_utils import set_seed

    from lerobot_pad.compat import MetaworldEnvConfig as MetaworldEnv
    from lerobot_pad.compat import rollout
    from lerobot_pad.evaluation.camera_size import stored_camera_size
    from lerobot_pad.metaworld.rendering import check_rendering
    from lerobot_pad.metaworld.scene import SCENES, metaworld_scene
    from lerobot_pad.metaworld.tasks import resolve_tasks
    from lerobot_pad.modeling_pad import PadPolicy

    for name, value, least in (("n_episodes", n_episodes, 1), ("max_steps", max_steps, 1), ("tile", tile, 8),
                               ("fps", fps, 1), ("num_inference_steps", num_inference_steps, 1),
                               ("image_size", image_size, 1)):
        if value is not None and value < least:
            raise RolloutSettingsError(f"{name} must be at least {least}, got {value}.")
    if scene not in SCENES:
        raise RolloutSettingsError(f"scene must be one of {', '.join(SCENES)} (the scene the demos were recorded "
                                   f"in), got {scene!r}.")
    tasks = resolve_tasks(task)  # unknown names: an error listing the valid ones, before anything is built
    local = Path(checkpoint)
    if local.exists() and not (local / "config.json").is_file():
        raise RolloutSettingsError(
            f"{local} is not a policy checkpoint (no config.json): pass a pretrained_model folder."
        )
    check_rendering()
    output_dir = Path(output_dir)

    with contextlib.ExitStack() as frames_as_in_training:  # what lerobot-pad-eval --scene, --image_size patch
        frames_as_in_training.enter_context(metaworld_scene(scene))  # before the env's first render
        if image_size is not None:
            frames_as_in_training.enter_context(stored_camera_size(image_size))
        # The order of lerobot-eval's eval_main: seed, envs, policy, processors (so the RNG streams match).
        set_seed(seed)
        env_cfg = MetaworldEnv(task=",".join(tasks))  # groups expanded here ("all" too, which LeRobot lacks)
        envs = make_env(env_cfg, n_envs=1, use_async_envs=False)
        try:
            policy_cfg = PreTrainedConfig.from_pretrained(checkpoint)
            policy_cfg.pretrained_path = Path(checkpoint) if local.exists() else checkpoint
            policy_cfg.device = device
            policy = make_policy(cfg=policy_cfg, env_cfg=env_cfg, rename_map={})
            if not isinstance(policy, PadPolicy):
                raise RolloutSettingsError(f"{checkpoint} holds a {policy_cfg.type!r} policy, not a PAD one.")
            if num_inference_steps is not None:
                # what `lerobot-eval --policy.num_inference_steps=N` does
                policy.config.num_inference_steps = num_inference_steps
            policy.eval()
            preprocessor, postprocessor = make_processors(
                policy_cfg, policy_cfg.pretrained_path, device=str(policy.config.device), rename_map={}
            )
            env_preprocessor, env_postprocessor = make_env_pre_post_processors(env_cfg, policy_cfg)

            results: list[RolloutEpisode] = []
            with torch.no_grad():
                for vec_env in (vec for group in envs.values() for vec in group.values()):
                    task_name = vec_env.call("task")[0]
                    for episode in range(n_episodes):
                        recorder = ImaginationRecorder(policy, output_dir / task_name, episode, tile)
                        data = rollout(
                            env=vec_env,
                            policy=policy,
                            env_preprocessor=recorder.tap(env_preprocessor),
                            env_postprocessor=env_postprocessor,
                            preprocessor=preprocessor,
                            postprocessor=postprocessor,
                            seeds=[seed + episode],
                            render_callback=recorder,
                            max_episode_steps=max_steps,
                        )
                        # as eval_policy: the episode ends at its first done; success if any step succeeded
                        steps = int(torch.argmax(data["done"][0].to(int))) + 1
                        grids = recorder.finish()
                        video_path = output_dir / task_name / f"episode_{episode:04d}.mp4"
                        video = save_mp4(recorder.video_frames(), video_path, fps=fps)
                        result = RolloutEpisode(
                            task=task_name,
                            episode=episode,
                            seed=seed + episode,
                            success=bool(data["success"][0, :steps].any()),
                            steps=steps,
                            sum_reward=float(data["reward"][0, :steps].sum()),
                            replans=len(recorder.replan_steps),
                            video=video,
                            grids=grids,
                        )
                        print(result.summary())
                        results.append(result)
        finally:
            close_envs(envs)
        n = len(results)
        logger.info("imagined rollouts: %d episodes, %d successes", n, sum(r.success for r in results))
    return results
