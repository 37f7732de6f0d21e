"""`lerobot-eval` exactly as installed, with Meta-World episodes cut to MAX_STEPS (env var) so that
a CPU test stays short: python tests/lerobot_eval_short.py <lerobot-eval flags>. With
--max_episodes_rendered=N among the flags it runs `lerobot-pad-eval` (lerobot-eval with that many videos)."""

from __future__ import annotations

import os
import sys

from lerobot.scripts import lerobot_eval

from lerobot_pad.compat import MetaworldEnv

_init = MetaworldEnv.__init__


def _short_init(self, *args, **kwargs):
    _init(self, *args, **kwargs)
    self._max_episode_steps = int(os.environ["MAX_STEPS"])


MetaworldEnv.__init__ = _short_init

if __name__ == "__main__":
    if any(arg.startswith("--max_episodes_rendered") for arg in sys.argv[1:]):
        from lerobot_pad.cli.eval import main

        main()
    else:
        lerobot_eval.main()
