"""Offscreen rendering: can MuJoCo render here (a check run before anything renders: collection,
rollouts), and closing an env so that what its renders left behind cannot blank the next env's.

The check runs in a subprocess because an unusable MUJOCO_GL backend can make `import mujoco` itself fail,
and mujoco fixes its backend on import.
"""

from __future__ import annotations

import gc
import os
import subprocess
import sys
from typing import Any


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


def close_rendering_env(env: Any) -> None:
    """Closes the MuJoCo env `env` (gymnasium's `MujocoEnv`, or LeRobot's MetaworldEnv around one) and
    frees its render resources now, each in its own OpenGL context.

    gymnasium's offscreen viewer holds MuJoCo's render context (`MjrContext`: framebuffers, textures) in
    an object cycle, which Python frees at some later garbage collection. If that comes after another
    env's viewer has made its own OpenGL context current, MuJoCo deletes that context's objects, whose ids
    are the same in every context, and the other env renders all-black frames from then on (a collection
    of 3 demos of each of four tasks lost two whole episodes so).
    """
    base = getattr(env, "_env", env)  # LeRobot's MetaworldEnv wraps the metaworld env it renders with
    renderer = getattr(base, "mujoco_renderer", None)
    for viewer in list(getattr(renderer, "_viewers", {}).values()):
        if getattr(viewer, "con", None) is not None and getattr(viewer, "opengl_context", None) is not None:
            viewer.make_context_current()
            viewer.con.free()
    env.close()
    gc.collect()  # whatever else of it sits in cycles goes while no other env's context is current
