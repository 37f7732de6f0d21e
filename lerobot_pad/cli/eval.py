"""lerobot-pad-eval: LeRobot's lerobot-eval, unchanged, with the number of episodes it renders to video
as a flag. lerobot-eval renders the first 10 episodes of every task (its code sets 10; no flag changes
it), and in LeRobot's Meta-World env that render costs as much as the env step itself: about half of a
500-step episode on a CPU. The episodes, their seeds and eval_info.json are lerobot-eval's; without
videos the `video_paths` lists are empty.

    lerobot-pad-eval --policy.path=outputs/train/pad/checkpoints/last/pretrained_model \\
        --env.type=metaworld --env.task=button-press-topdown-v3 --eval.n_episodes=10 --eval.batch_size=1 \\
        [--max_episodes_rendered=0]

--max_episodes_rendered=N (default 0: no videos) renders the first N episodes of each task, as lerobot-eval
renders 10. --episode_log=PATH appends one JSON line per Meta-World episode to PATH: task, episode, its
initial state (hand, objects, goal), success, steps and return (lerobot_pad.evaluation.episode_log).
--paired_episodes=true makes each episode's initial state depend on its seed alone (lerobot-eval's
--seed plus the episode's index), as on LeRobot 0.5+: on 0.4.4 it otherwise depends on which earlier
episodes succeeded, so two policies would not face the same episodes. --image_size=N gives the policy
the env's camera frames resized to N x N exactly as lerobot-pad-collect-metaworld --image_size N stored
its demos (LeRobot's Meta-World env renders 480x480, and a policy that does not resize, such as ACT, would
otherwise see other frames than in training; lerobot_pad.evaluation.camera_size). --scene=fast renders the
env's fast scene, as lerobot-pad-collect-metaworld --scene fast recorded its demos (no shadows, reflections
or multisampling: several times cheaper; lerobot_pad.metaworld.scene); --scene=fast_recolored and
--scene=fast_moved_camera render the fast scene in another place (other colours, a moved camera) for a
policy deployed where its demos were not recorded. The episode log records both. Every other flag is
lerobot-eval's.
"""

from __future__ import annotations

import contextlib
import functools
import inspect
import sys
from pathlib import Path

from lerobot_pad.cli.flags import answer_help, take_flag

FLAG = "--max_episodes_rendered"
EPISODE_LOG = "--episode_log"
PAIRED = "--paired_episodes"
IMAGE_SIZE = "--image_size"
SCENE = "--scene"
ASYNC = "--eval.use_async_envs"


def take_render_flag(argv: list[str]) -> tuple[int, list[str]]:
    """(episodes to render, the other arguments) from `argv`: `--max_episodes_rendered=N` or
    `--max_episodes_rendered N`, default 0."""
    value, rest = take_flag(argv, FLAG)
    if value is not None and not value.isdigit():
        raise SystemExit(f"{FLAG} takes a number of episodes (0: no videos), got {value!r}.")
    return int(value or 0), rest


def main(argv: list[str] | None = None) -> None:
    answer_help(sys.argv[1:] if argv is None else argv, __doc__, "lerobot-eval")
    from lerobot.scripts import lerobot_eval

    rendered, rest = take_render_flag(sys.argv[1:] if argv is None else argv)
    episode_log_path, rest = take_flag(rest, EPISODE_LOG)
    paired, rest = take_flag(rest, PAIRED)
    if paired not in (None, "true", "false"):
        raise SystemExit(f"{PAIRED} takes true or false, got {paired!r}.")
    image_flag, rest = take_flag(rest, IMAGE_SIZE)
    if image_flag is not None and not (image_flag.isdigit() and int(image_flag) > 0):
        raise SystemExit(f"{IMAGE_SIZE} takes the side in pixels of the stored demos' frames (e.g. 96), "
                         f"got {image_flag!r}.")
    image_size = None if image_flag is None else int(image_flag)
    from lerobot_pad.metaworld.scene import SCENES, metaworld_scene

    scene, rest = take_flag(rest, SCENE)
    scene = scene or "default"
    if scene not in SCENES:
        raise SystemExit(f"{SCENE} takes one of {', '.join(SCENES)} (the scene the demos were recorded in), "
                         f"got {scene!r}.")
    evaluate = lerobot_eval.eval_policy_all
    if "max_episodes_rendered" not in inspect.signature(evaluate).parameters:
        raise SystemExit(
            "This LeRobot's lerobot_eval.eval_policy_all takes no max_episodes_rendered: run lerobot-eval itself "
            "(it renders its own number of episodes), or install the LeRobot version in pyproject.toml."
        )

    @functools.wraps(evaluate)
    def evaluate_rendering(*args, **kwargs):
        kwargs["max_episodes_rendered"] = rendered
        return evaluate(*args, **kwargs)

    lerobot_eval.eval_policy_all = evaluate_rendering  # eval_main looks it up when it runs
    if scene != "default" or paired == "true" or episode_log_path:  # patches of this process's env class
        async_flag, rest = take_flag(rest, ASYNC)
        if async_flag not in (None, "false"):
            raise SystemExit(f"{SCENE}, {PAIRED} and {EPISODE_LOG} act in this process: lerobot-eval's async envs "
                             f"(LeRobot 0.5+ starts them in new processes) would not see them; drop {ASYNC}.")
        rest = [*rest, f"{ASYNC}=false"]
    sys.argv = [sys.argv[0], *rest]  # lerobot-eval's draccus parser reads sys.argv
    try:
        with contextlib.ExitStack() as stack:
            from lerobot_pad.evaluation.camera_size import stored_camera_size
            from lerobot_pad.evaluation.episode_log import episode_log, paired_episodes

            if paired == "true":
                stack.enter_context(paired_episodes())
            if image_size is not None:
                stack.enter_context(stored_camera_size(image_size))
            if scene != "default":
                stack.enter_context(metaworld_scene(scene))
            if episode_log_path:
                stack.enter_context(episode_log(Path(episode_log_path), image_size=image_size, scene=scene))
            lerobot_eval.main()
    finally:
        lerobot_eval.eval_policy_all = evaluate
