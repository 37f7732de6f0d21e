"""Writing a co-training mixture (`MixJob`): open the sources, write the planned episodes as one
LeRobotDataset, rewrite its stats from the robot episodes; resumable.

What the output holds, per frame:
    - `observation.image`: the robot's camera or a video source's camera, resized to S x S (antialiased
      bilinear, aspect ratio not kept);
    - or, when the robot has several colour cameras and `--robot_camera` names none (an SO-100's front and
      wrist cameras), each under its own key, so that the policy later finds them on the robot: the first
      holds the video sources' frames, the others have `<name>_is_pad` flags (`features.camera_is_pad`),
      False on robot frames; video frames, which have one camera, get a black picture and True for them,
      so that PAD masks them;
    - `observation.state`, `action`: the robot's, with its sizes and names; zeros on video frames;
    - `pose_is_pad` (`features.POSE_IS_PAD`): False on robot frames, True on video frames;
    - when the robot dataset has a depth camera (`features.DEPTH`): that camera resized to S x S and
      `extra_is_pad` (False on robot frames; video frames get a black depth image and True);
    - the frame's own task string.
  Every other robot feature (observation.environment_state, next.reward, next.success, task_id, the
  other cameras when `--robot_camera` picks one) is dropped; the plan lists them.

Frame rates. The output has the robot's fps. By default a video frame becomes one output step, so PAD's
`frame_interval` counts source frames, not seconds: 4 steps are 0.05 s of an 80 fps Meta-World demo and
0.8 s of 5 fps BridgeData-v2, as in the authors' code, which indexes frames. `video_stride` N keeps every
N-th frame of the video sources that are faster than wanted. `match_fps` instead resamples every video
source to the robot's fps (output step j shows the source frame at or before j / fps: a 5 fps source's
frames repeat 6 times in a 30 fps mixture, a faster one's are skipped), so that a horizon in seconds
(`--policy.frame_interval_s`) is the same future in every source. The plan prints the seconds per output
step of each source.

Normalisation statistics. LeRobot computes stats over all frames, and the video frames' zeros would
widen the min/max of observation.state and action (PAD normalises them min-max to [-1, 1]). After
writing, `meta/stats.json` is rewritten (atomically) from LeRobot's own per-episode stats with
`aggregate_stats`: state, action and depth over the robot episodes only, everything else over all
episodes. Repeating robot episodes changes only the counts, not min/max/mean/std.

Scenes. Meta-World sources rendered in different scenes (lerobot_pad.metaworld.scene, as their
datasets record) are refused; the mixture records the scene its sources record. With
`video_in_another_scene` the video sources (all of one scene) may be of another scene than the robot
demos, on purpose: demos of one place, video of the place the policy is deployed in. The mixture then
records the video's scene, the one to evaluate in, and the robot demos' beside it.

Resuming. `meta/pad_mix.json` records the request (sources, their sizes, the settings) and the plan:
which source episode (and repeat) each output episode is. The plan is deterministic given the seed, so
rerunning the same command continues after the last complete episode; another request for an existing
output is refused with the differences named. Ctrl-C or SIGTERM stops after the episode being written
and leaves a dataset that loads; only SIGKILL can leave a broken one.
"""

from __future__ import annotations

import json
import logging
import shutil
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata
from lerobot.utils.constants import ACTION, OBS_STATE
from PIL import Image
from tqdm import tqdm

from lerobot_pad.atomic import write_text
from lerobot_pad.compat import finish_dataset, resume_dataset
from lerobot_pad.datasets.interrupts import InterruptGuard
from lerobot_pad.datasets.mixing.output import mix_features, write_robot_only_stats
from lerobot_pad.datasets.mixing.plan import (
    FRACTION_TOLERANCE,
    ROBOT,
    MixConfig,
    MixingError,
    MixPlan,
    PlanMismatchError,
    PlannedEpisode,
    plan_mix,
)
from lerobot_pad.datasets.mixing.sources import Source, main_camera
from lerobot_pad.datasets.writing import existing_info, feature_signature, save_episode
from lerobot_pad.features import DEPTH, EXTRA_IS_PAD, POSE_IS_PAD, camera_is_pad
from lerobot_pad.metaworld.scene import common_scene, record_scene, scene_record

MIX_INFO = Path("meta") / "pad_mix.json"
PLAN_COLUMNS = ["source", "source_episode", "repeat", "frames"]

logger = logging.getLogger(__name__)


# ---- the run --------------------------------------------------------------------------------------


def _record_json(record: dict[str, Any]) -> str:
    """`meta/pad_mix.json`: indented, one planned episode per line."""
    episodes = record["plan"]["episodes"]
    text = json.dumps(record, indent=2)
    if episodes:
        indented = json.dumps(episodes, indent=2).replace("\n", "\n    ")
        rows = ",\n      ".join(json.dumps(row) for row in episodes)
        text = text.replace(indented, f"[\n      {rows}\n    ]")
    return text


@dataclass
class MixSummary:
    """What a mixing run did."""

    root: Path
    plan: MixPlan
    episodes_before: int = 0
    episodes_written: int = 0
    frames_written: int = 0
    seconds: float = 0.0
    interrupted: bool = False
    robot_frames_in_file: int = 0
    frames_in_file: int = 0

    @property
    def achieved_fraction(self) -> float:
        return self.robot_frames_in_file / self.frames_in_file if self.frames_in_file else float("nan")

    def report(self) -> str:
        rate = self.frames_written / self.seconds if self.seconds > 0 else 0.0
        done = self.episodes_before + self.episodes_written
        lines = [
            (
                f"{'Interrupted' if self.interrupted else 'Done'}: {self.episodes_written} episodes "
                f"({self.frames_written} frames) written to {self.root} in {self.seconds:.1f} s ({rate:.1f} frames/s); "
                f"{done}/{len(self.plan.episodes)} episodes of the plan, {self.episodes_before} were there before."
            ),
            (
                f"Robot fraction of the file: {self.achieved_fraction:.4f} ({self.robot_frames_in_file} of "
                f"{self.frames_in_file} frames; planned {self.plan.robot_fraction:.4f})."
            ),
        ]
        if done < len(self.plan.episodes):
            lines.append("Run the same command again to write the missing episodes.")
        return "\n".join(lines)


def _differences(recorded: Any, now: Any, path: str = "") -> list[str]:
    """Readable differences between two JSON-like values."""
    if isinstance(recorded, dict) and isinstance(now, dict):
        return [
            diff
            for key in sorted(set(recorded) | set(now))
            for diff in _differences(recorded.get(key), now.get(key), f"{path}.{key}" if path else key)
        ]
    if isinstance(recorded, list) and isinstance(now, list) and len(recorded) == len(now):
        return [
            diff
            for i, (a, b) in enumerate(zip(recorded, now, strict=True))
            for diff in _differences(a, b, f"{path}[{i}]")
        ]
    if isinstance(recorded, list) and isinstance(now, list):
        return [f"{path}: {len(recorded)} recorded, {len(now)} now"]
    return [] if recorded == now else [f"{path}: {recorded!r} recorded, {now!r} now"]


class MixJob:
    """A checked mixing run: sources opened, plan made, output folder examined; nothing written yet."""

    def __init__(self, config: MixConfig):
        config.validate()
        self.config = config
        self.robot = Source(config.robot, "robot", config.video_backend)
        resample = self.robot.fps if config.match_fps else None
        self.videos = [Source(spec, "video", config.video_backend, resample) for spec in config.videos]
        self.sources = [self.robot, *self.videos]
        for video in self.videos:
            same = video.spec.root.resolve() == self.robot.spec.root.resolve()
            if same and (shared := sorted(set(video.episode_ids) & set(self.robot.episode_ids))):
                raise MixingError(
                    f"{video.spec.root} is the robot source too and episodes {shared[:5]}{'...' if len(shared) > 5 else ''} "
                    "would be both robot demos and video: skip them in the video with "
                    "--video_skip_episodes_per_task (at least --robot_episodes_per_task)."
                )
        self.scene, self.robot_scene = self._scenes(config)
        height, width = self.robot.meta.features[self.robot.camera]["shape"][:2]
        if config.image_size is None and height != width:
            raise MixingError(
                f"The robot camera {self.robot.camera} is {height}x{width}, not square: pass --image_size."
            )
        self.image_size = config.image_size or height
        self.features = mix_features(self.robot, self.image_size)
        self.plan = plan_mix(
            self.robot.lengths(),
            [video.lengths() for video in self.videos],
            config.robot_fraction,
            config.max_robot_repeats,
            config.seed,
        )
        self.record = {
            "request": {
                "robot": self.robot.fingerprint(),
                "videos": [video.fingerprint() for video in self.videos],
                "robot_fraction": config.robot_fraction,
                "max_robot_repeats": config.max_robot_repeats,
                "seed": config.seed,
                "image_size": self.image_size,
                # only when set, so that the requests of mixtures written before the option stay the same
                **({"video_in_another_scene": True} if config.video_in_another_scene else {}),
            },
            "plan": {
                "fps": self.robot.fps,
                "robot_repeats": self.plan.robot_repeats,
                "robot_frames": self.plan.robot_frames,
                "video_frames": self.plan.video_frames,
                "robot_fraction": self.plan.robot_fraction,
                "robot_only_stats": [key for key in (OBS_STATE, ACTION, DEPTH) if key in self.features],
                "episode_columns": PLAN_COLUMNS,
                "episodes": [[e.source, e.episode, e.repeat, e.frames] for e in self.plan.episodes],
            },
        }
        self.episodes_done = self._examine_output()

    def _scenes(self, config: MixConfig) -> tuple[str | None, str | None]:
        """(the mixture's scene, the robot demos' when it is another): the scene its sources record, or with
        `video_in_another_scene` the video's, with the robot's beside it."""
        try:
            if not config.video_in_another_scene:
                return common_scene([source.spec.root for source in self.sources]), None
            video = common_scene([source.spec.root for source in self.videos])
        except ValueError as err:
            raise MixingError(f"Cannot mix: {err}.") from None
        robot = scene_record(self.robot.spec.root)
        if robot is None or video is None:
            missing = self.robot.spec.root if robot is None else ", ".join(str(v.spec.root) for v in self.videos)
            raise MixingError(f"--video_in_another_scene mixes two Meta-World scenes, and {missing} records none "
                              "(meta/metaworld_scene.json); collect it with lerobot-pad-collect-metaworld --scene.")
        if robot == video:
            raise MixingError(f"--video_in_another_scene: the video is rendered in the robot demos' scene ({robot}); "
                              "drop the flag.")
        return video, robot

    def _examine_output(self) -> int:
        """Episodes the output already holds of this plan (0: none, or no dataset yet).

        Raises:
            PlanMismatchError: The output holds something else, or a mixture of another request.
        """
        root = self.config.root
        info = existing_info(root, MixingError)
        if info is None:
            return 0
        if not (root / MIX_INFO).is_file():  # even without episodes: not ours to delete
            raise PlanMismatchError(
                f"{root} holds a LeRobot dataset that lerobot-pad-mix-datasets did not write (no {MIX_INFO}); "
                "nothing was written. Pick another --dataset.root."
            )
        if info["total_episodes"] == 0:
            return 0  # left by a run of ours killed before its first episode: written anew
        recorded = json.loads((root / MIX_INFO).read_text())
        differences = _differences(recorded.get("request"), self.record["request"])
        differences += _differences(feature_signature(info["features"]), feature_signature(self.features), "features")
        if not differences and recorded.get("plan") != self.record["plan"]:
            differences.append(
                "the plan computed from the same request differs (another version of the mixer)"
            )
        if differences:
            raise PlanMismatchError(
                f"{root} holds a mixture of another request, so this run will not continue it and wrote nothing "
                f"({'; '.join(differences)}). Rerun with the sources and settings recorded in {root / MIX_INFO}, "
                "or pick another --dataset.root."
            )
        done = int(info["total_episodes"])
        lengths = list(LeRobotDatasetMetadata(self.config.repo_id, root=root).episodes["length"])
        if lengths != [e.frames for e in self.plan.episodes[:done]]:
            raise PlanMismatchError(
                f"The episodes in {root} do not have the planned lengths; the dataset was changed after "
                "mixing. Pick another --dataset.root."
            )
        return done

    def describe(self) -> str:
        """The plan, as printed before writing."""
        plan, lines = self.plan, []
        for index, source in enumerate(self.sources):
            name = "robot" if index == ROBOT else f"video {index}"
            lengths = source.lengths()
            stride = f", stride {source.spec.stride}" if source.spec.stride > 1 else ""
            stride += f", resampled to {source.resample_to:g} fps" if source.resample_to else ""
            lines.append(
                f"  {name} {source.spec.root} ({', '.join(source.image_keys)}): {len(lengths)} episodes, {sum(lengths)} frames "
                f"at {source.fps} fps{stride} -> {source.seconds_per_step:.4g} s per output step"
            )
        robot_out = plan.robot_frames / plan.robot_repeats
        lines = [
            f"Mixing into {self.config.root} ({self.robot.fps} fps, {self.image_size}x{self.image_size} images):",
            *lines,
            (
                f"  plan: {plan.robot_episodes} robot episodes x {plan.robot_repeats} repeats = {plan.robot_frames} "
                f"frames ({robot_out:.0f} per repeat); {plan.video_episodes_taken} of {plan.video_episodes_available} "
                f"video episodes = {plan.video_frames} of {plan.video_frames_available} frames"
            ),
            (
                f"  robot fraction: {plan.robot_fraction:.4f} (requested {self.config.robot_fraction}), "
                f"{len(plan.episodes)} episodes, {plan.robot_frames + plan.video_frames} frames"
            ),
        ]
        if abs(plan.robot_fraction - self.config.robot_fraction) > FRACTION_TOLERANCE:
            lines.append(
                "  note: whole episodes cannot reach the requested fraction; add video (or allow more "
                "--max_robot_repeats) to lower it."
                if plan.robot_fraction > self.config.robot_fraction
                else "  note: whole episodes cannot reach the requested fraction."
            )
        dropped = self.robot.dropped_features()
        if dropped:
            lines.append(f"  robot features not carried over: {', '.join(dropped)}")
        if self.episodes_done:
            lines.append(f"  resuming: {self.episodes_done} of {len(plan.episodes)} episodes are written")
        return "\n".join(lines)

    def run(self) -> MixSummary:
        """Writes the missing episodes of the plan, one whole episode at a time, then fixes the stats.

        An interrupt (SIGINT, SIGTERM, KeyboardInterrupt) stops after the episode being written; the
        dataset then holds every complete episode, loads, and has consistent stats.
        """
        config, root = self.config, self.config.root
        summary = MixSummary(root=root, plan=self.plan, episodes_before=self.episodes_done)
        if self.episodes_done == len(self.plan.episodes):
            self._finish(summary)
            return summary
        if self.episodes_done:
            dataset = resume_dataset(config.repo_id, root, config.image_writer_threads)
        else:
            shutil.rmtree(root, ignore_errors=True)
            dataset = LeRobotDataset.create(
                config.repo_id,
                fps=self.robot.fps,
                features=self.features,
                root=root,
                robot_type=self.robot.meta.robot_type,
                use_videos=False,
                image_writer_threads=config.image_writer_threads,
            )
            write_text(root / MIX_INFO, _record_json(self.record))
            if self.scene is not None:  # the sources' render scene (lerobot_pad.metaworld.scene)
                record_scene(root, self.scene, robot_scene=self.robot_scene)
        start = time.perf_counter()
        todo = self.plan.episodes[self.episodes_done :]
        with (
            InterruptGuard() as guard,
            warnings.catch_warnings(),
            tqdm(
                total=len(self.plan.episodes),
                initial=self.episodes_done,
                desc="episodes",
                unit="ep",
                disable=not config.progress,
            ) as bar,
        ):
            # LeRobot's stats of the bool flags warn at every episode.
            warnings.filterwarnings("ignore", message="Converting input from bool", category=RuntimeWarning)
            try:
                for entry in todo:
                    with guard.deferred():
                        self._write_episode(dataset, entry)
                    summary.episodes_written += 1
                    summary.frames_written += entry.frames
                    bar.update(1)
            except KeyboardInterrupt:
                summary.interrupted = True
            finally:
                with guard.deferred():
                    _close_dataset(dataset)
                    if self.episodes_done + summary.episodes_written == 0:
                        shutil.rmtree(root, ignore_errors=True)  # leave no dataset without episodes
                    else:
                        self._finish(summary)
                summary.seconds = time.perf_counter() - start
        return summary

    def _finish(self, summary: MixSummary) -> None:
        write_robot_only_stats(self.config.root, self.record["plan"]["robot_only_stats"])
        done = self.plan.episodes[: summary.episodes_before + summary.episodes_written]
        summary.robot_frames_in_file = sum(e.frames for e in done if e.source == ROBOT)
        summary.frames_in_file = sum(e.frames for e in done)

    def _write_episode(self, dataset: LeRobotDataset, entry: PlannedEpisode) -> None:
        size, robot = self.image_size, entry.source == ROBOT
        depth = DEPTH in self.features
        blank_depth = np.zeros(self.features[DEPTH]["shape"], np.uint8) if depth else None
        zeros = {
            key: np.zeros(self.features[key]["shape"], self.features[key]["dtype"])
            for key in (OBS_STATE, ACTION)
        }
        pad = np.array([not robot])
        black = Image.new("RGB", (size, size))  # the robot's other cameras on a video frame (flagged)
        for source_frame in self.sources[entry.source].frames(entry.episode):
            frame = {
                main_camera(self.robot): _resize(source_frame[self.sources[entry.source].camera], size),
                POSE_IS_PAD: pad,
            }
            for camera in self.robot.other_cameras:
                frame[camera] = _resize(source_frame[camera], size) if robot else black
                frame[camera_is_pad(camera)] = pad
            frame.update({key: source_frame[key] for key in (OBS_STATE, ACTION)} if robot else zeros)
            if depth:
                frame[DEPTH] = _resize(source_frame[DEPTH], size) if robot else blank_depth
                frame[EXTRA_IS_PAD] = source_frame.get(EXTRA_IS_PAD, pad) if robot else pad
            frame["task"] = source_frame["task"]
            dataset.add_frame(frame)
        save_episode(dataset)


def _resize(image: Image.Image, size: int) -> Image.Image:
    """`image` as a size x size RGB picture, antialiased bilinear (as the collector and PAD resize)."""
    if image.mode != "RGB":
        image = image.convert("RGB")
    if image.size == (size, size):
        return image
    return image.resize((size, size), Image.Resampling.BILINEAR)


def _close_dataset(dataset: LeRobotDataset) -> None:
    """Finishes the image writes, closes the parquet files and drops unsaved frames' temporary images."""
    finish_dataset(dataset)
    shutil.rmtree(dataset.root / "images", ignore_errors=True)


def mix_datasets(config: MixConfig) -> MixSummary:
    """Checks everything, then writes (or continues) the mixture; see the module docstring."""
    job = MixJob(config)
    logger.info(job.describe())
    return job.run()
