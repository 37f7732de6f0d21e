"""Pictures of what PAD imagines: the current frame beside the k predicted future frames (and the true
ones where known), as PNG grids and MP4 videos.

Dataset mode, for the frames of a dataset episode (true future frames in the second row):

    lerobot-pad-imagine --policy.path=outputs/train/pad/checkpoints/last/pretrained_model \\
        --dataset.root=data/pad_toy --episode 0 --output_dir outputs/imagined [--mode forward_dynamics]

--mode forward_dynamics imagines the frames from the episode's own actions (what the model thinks those
actions do, above what they did); a policy trained with --policy.noise_levels=independent learned it.

Rollout mode, while the policy acts in LeRobot's Meta-World env (lerobot-eval's own rollout; one MP4 per
episode with the env frame beside the imagined ones, a PNG grid per replan; see lerobot_pad.viz.rollout):

    lerobot-pad-imagine --policy.path=<pretrained_model> --env.task=reach-v3 [--eval.n_episodes=1] [--max_steps N] \
        [--scene fast] [--image_size 96]

--scene and --image_size show the env as lerobot-pad-eval's flags of the same names do: in the scene the
demos were recorded in, its frames at the demos' size.
"""

from __future__ import annotations

import argparse

from lerobot_pad.cli.flags import refuse_renamed

DATASET_ONLY = ("repo_id", "episode", "every", "mode")
ROLLOUT_ONLY = ("env_type", "n_episodes", "max_steps", "tile", "fps", "scene", "image_size")
FLAGS = {"repo_id": "dataset.repo_id", "env_type": "env.type", "n_episodes": "eval.n_episodes"}  # dest -> flag
RENAMED = {"--checkpoint": "--policy.path", "--dataset_root": "--dataset.root", "--repo_id": "--dataset.repo_id",
           "--n_episodes": "--eval.n_episodes", "--num_inference_steps": "--policy.num_inference_steps",
           "--device": "--policy.device"}


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--policy.path", dest="checkpoint", required=True,
                        help="a PAD pretrained_model folder (as lerobot-eval's --policy.path)")
    mode = parser.add_argument_group("what to imagine on (exactly one)")
    mode.add_argument("--dataset.root", dest="dataset_root", default=None,
                      help="dataset mode: a LeRobotDataset folder")
    mode.add_argument("--env.task", dest="env_task", default=None,
                      help="rollout mode: Meta-World task(s) as lerobot-eval takes them, e.g. reach-v3")
    dataset = parser.add_argument_group("dataset mode")
    dataset.add_argument("--dataset.repo_id", dest="repo_id", default=None,
                         help="dataset repo id (default: read from the checkpoint's train config)")
    dataset.add_argument("--episode", type=int, default=None, help="dataset episode (default 0)")
    dataset.add_argument("--every", type=int, default=None, help="frames between two pictures (default k * interval)")
    dataset.add_argument("--mode", default=None, choices=["policy", "forward_dynamics", "video"],
                         help="policy (default): the frames the policy expects; forward_dynamics: the frames it "
                              "expects from the episode's own actions (best with --policy.noise_levels=independent); "
                              "video: frames only")
    rollout = parser.add_argument_group("rollout mode")
    rollout.add_argument("--env.type", dest="env_type", default=None, choices=["metaworld"],
                         help="LeRobot's env (Meta-World, the default and only one)")
    rollout.add_argument("--eval.n_episodes", dest="n_episodes", type=int, default=None,
                         help="episodes per task (default 1)")
    rollout.add_argument("--max_steps", type=int, default=None, help="cut episodes after N steps (default: the env's 500)")
    rollout.add_argument("--tile", type=int, default=None, help="side of each picture in pixels (default 128)")
    rollout.add_argument("--fps", type=int, default=None, help="video frame rate (default 20; lerobot-eval uses 80)")
    rollout.add_argument("--scene", default=None,
                         help="the env's scene, as lerobot-pad-eval --scene: the one the demos were recorded in "
                         "(default: the env's own)")
    rollout.add_argument("--image_size", type=int, default=None,
                         help="camera frames resized to N x N as the demos were stored, as lerobot-pad-eval "
                         "--image_size (default: the env's 480)")
    parser.add_argument("--policy.num_inference_steps", dest="num_inference_steps", type=int, default=None,
                        help="denoising steps (default: the checkpoint's)")
    parser.add_argument("--output_dir", default="outputs/imagined")
    parser.add_argument("--seed", type=int, default=None,
                        help="default 0 (dataset mode), 1000 as lerobot-eval (rollout mode: episode i gets seed + i)")
    parser.add_argument("--policy.device", dest="device", default="cpu")
    refuse_renamed(parser, RENAMED)
    return parser


def main(argv: list[str] | None = None) -> None:
    parser = _parser()
    args = parser.parse_args(argv)
    if (args.dataset_root is None) == (args.env_task is None):
        parser.error(
            "give exactly one of --dataset.root=<dir> (pictures for a dataset episode) or --env.task=<task> "
            "(a rollout in LeRobot's Meta-World env)"
            + (", not both." if args.dataset_root is not None else ".")
        )
    wrong = ROLLOUT_ONLY if args.dataset_root is not None else DATASET_ONLY
    given = [f"--{FLAGS.get(name, name)}" for name in wrong if getattr(args, name) is not None]
    if given:
        this = "--dataset.root" if args.dataset_root is not None else "--env.task"
        parser.error(f"{', '.join(given)} cannot be used with {this}.")

    if args.env_task is not None:
        from lerobot_pad.metaworld.rendering import RenderingUnavailableError
        from lerobot_pad.metaworld.tasks import UnknownTaskError
        from lerobot_pad.viz.rollout import (
            DEFAULT_FPS,
            DEFAULT_SEED,
            DEFAULT_TILE,
            RolloutSettingsError,
            imagine_rollout,
        )

        try:
            results = imagine_rollout(
                args.checkpoint, args.env_task, n_episodes=1 if args.n_episodes is None else args.n_episodes,
                output_dir=args.output_dir, seed=DEFAULT_SEED if args.seed is None else args.seed,
                max_steps=args.max_steps, num_inference_steps=args.num_inference_steps, device=args.device,
                tile=DEFAULT_TILE if args.tile is None else args.tile, fps=DEFAULT_FPS if args.fps is None else args.fps,
                scene=args.scene or "default", image_size=args.image_size,
            )
        except (RolloutSettingsError, UnknownTaskError, RenderingUnavailableError) as e:
            parser.exit(2, f"{parser.prog}: error: {e}\n")
        successes = sum(r.success for r in results)
        print(f"imagined rollouts: {successes}/{len(results)} successful; videos and PNG grids in {args.output_dir}")
        return

    from lerobot_pad.viz.episode import imagine_episode

    paths = imagine_episode(
        args.checkpoint, args.dataset_root, args.repo_id, 0 if args.episode is None else args.episode,
        args.output_dir, args.every, args.num_inference_steps, 0 if args.seed is None else args.seed, args.device,
        mode=args.mode or "policy",
    )
    print(f"imagined futures: {len(paths) - 1} PNG grids and {paths[-1]}")


if __name__ == "__main__":
    main()
