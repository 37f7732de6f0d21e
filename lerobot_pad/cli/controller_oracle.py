"""Is the pose controller good enough? Drive it with perfect predictions and count successes.

The scripted expert runs an episode in LeRobot's Meta-World env; from the same start, PAD's pose-target
controller is given at every replan the pose a perfect model would predict (the expert's own,
frame_interval frames ahead). Prints a table of expert and oracle successes per task
(see lerobot_pad.evaluation.controller_oracle):

    lerobot-pad-controller-oracle --tasks button-press-topdown-v3,drawer-close-v3,door-close-v3
    lerobot-pad-controller-oracle --tasks easy --max_replans 0   # 0: no cap on predictions
"""

from __future__ import annotations

import argparse
import os

from lerobot_pad.cli.flags import refuse_renamed


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tasks", default="button-press-topdown-v3,drawer-close-v3,door-close-v3",
                        help="task names or difficulty groups, comma-separated")
    parser.add_argument("--eval.n_episodes", dest="n_episodes", type=int, default=5, help="episodes per task")
    parser.add_argument("--seed", type=int, default=1000)
    parser.add_argument("--frame_interval", type=int, default=4, help="as the policy's --policy.frame_interval")
    parser.add_argument("--max_steps_per_target", type=int, default=50, help="the authors': 50")
    parser.add_argument("--max_replans", type=int, default=20, help="the authors': 20; 0 = no cap")
    refuse_renamed(parser, {"--episodes": "--eval.n_episodes"})
    args = parser.parse_args(argv)
    os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco is imported

    from lerobot_pad.evaluation.controller_oracle import oracle_table, run_oracle
    from lerobot_pad.metaworld.tasks import resolve_tasks

    max_replans = args.max_replans or None
    rows = run_oracle(resolve_tasks(args.tasks), args.n_episodes, args.seed, args.frame_interval,
                      args.max_steps_per_target, max_replans)
    print(oracle_table(rows, args.frame_interval, args.max_steps_per_target, max_replans))


if __name__ == "__main__":
    main()
