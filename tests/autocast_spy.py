"""lerobot-train or lerobot-eval exactly as installed, with PAD's denoiser saying on its first call (and on the
first call after a change) whether it runs under CPU autocast and in which dtype:

    python tests/autocast_spy.py train <lerobot-train flags>
    python tests/autocast_spy.py eval <lerobot-eval flags>     (episodes cut to $MAX_STEPS env steps)

Each such call prints one line `PAD denoiser: autocast=<True|False> dtype=<torch dtype> output=<dtype>`, so a
test sees which precision LeRobot's own loop gave the model (accelerate's mixed precision in training,
`--policy.use_amp` in lerobot-eval), not only that the command finished.
"""

from __future__ import annotations

import sys

import torch

from lerobot_pad.model.dit import IMAGE, JointDiT

_forward = JointDiT.forward
_reported: set[tuple] = set()


def _reporting_forward(self: JointDiT, x, timesteps, text, pose_timesteps=None):
    out = _forward(self, x, timesteps, text, pose_timesteps=pose_timesteps)
    enabled = torch.is_autocast_enabled("cpu")
    state = (enabled, torch.get_autocast_dtype("cpu") if enabled else None, out[IMAGE].dtype)
    if state not in _reported:
        _reported.add(state)
        print(f"PAD denoiser: autocast={state[0]} dtype={state[1]} output={state[2]}", flush=True)
    return out


JointDiT.forward = _reporting_forward

if __name__ == "__main__":
    command = sys.argv.pop(1) if len(sys.argv) > 1 else ""
    if command == "train":
        from lerobot.scripts import lerobot_train

        lerobot_train.main()
    elif command == "eval":
        import lerobot_eval_short  # noqa: F401  (cuts Meta-World episodes to MAX_STEPS)
        from lerobot.scripts import lerobot_eval

        lerobot_eval.main()
    else:
        raise SystemExit("usage: python tests/autocast_spy.py train|eval <flags>")
