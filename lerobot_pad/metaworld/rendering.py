"""Can MuJoCo render offscreen here? A check run before anything renders (collection, rollouts).

Runs in a subprocess because an unusable MUJOCO_GL backend can make `import mujoco` itself fail, and
mujoco fixes its backend on import.
"""

from __future__ import annotations

import os
import subprocess
import sys


class RenderingUnavailableError(RuntimeError):
    """MuJoCo cannot render offscreen with the OpenGL backend MUJOCO_GL selects."""


def check_rendering() -> None:
    """Renders a tiny scene the way LeRobot's env renders (gymnasium's MuJoCo offscreen viewer).

    Raises:
        RenderingUnavailableError: The render failed; the message says which MUJOCO_GL to set and which
            Debian package provides it.
    """
    probe = (
        "import mujoco\n"
        "from gymnasium.envs.mujoco.mujoco_rendering import OffScreenViewer\n"
        "model = mujoco.MjModel.from_xml_string('<mujoco><worldbody><geom size=\"1\"/></worldbody></mujoco>')\n"
        "viewer = OffScreenViewer(model, mujoco.MjData(model), width=8, height=8)\n"
        "viewer.render(render_mode='rgb_array')\n"
        "viewer.close()\n"
    )
    run = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=False)
    if run.returncode != 0:
        reason = (run.stderr.strip().splitlines() or ["no error message"])[-1]
        backend = os.environ.get("MUJOCO_GL", "")
        raise RenderingUnavailableError(
            f"MuJoCo cannot render offscreen with MUJOCO_GL={backend!r} ({reason}). Set MUJOCO_GL=egl "
            "(Debian packages libegl1 and libegl-mesa0, or an NVIDIA driver) or MUJOCO_GL=osmesa (Debian "
            "package libosmesa6), e.g. `MUJOCO_GL=egl lerobot-pad-collect-metaworld ...`."
        )


