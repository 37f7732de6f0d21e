"""Pictures of what PAD imagines: drawing and saving (drawing), for a dataset episode (episode), while
the policy acts in LeRobot's Meta-World env (rollout). The command line is lerobot_pad.cli.imagine."""
