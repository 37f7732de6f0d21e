"""How LeRobot's Meta-World env renders its camera: the env's own scene, or a fast one.

The env's scene (a 4096 shadow map, 4x multisampling, reflections) makes every render of the 480x480
camera cost a few hundred milliseconds of CPU under Mesa's software EGL, and rendering dominates a CPU
evaluation: lerobot-eval renders every step, and a failed episode runs 500 of them. The fast scene turns
shadows, reflections and multisampling off (`benchmarks/bench_scene.py` prints both costs). Its pictures
differ (no shadows, harder edges), so a policy is evaluated in the scene its demos were recorded in:
`lerobot-pad-collect-metaworld --scene fast` and `lerobot-pad-eval --scene=fast`.
"""

from __future__ import annotations

import contextlib
import json
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

from lerobot_pad import compat
from lerobot_pad.atomic import write_text

SCENES = ("default", "fast")
SCENE_FILE = Path("meta") / "metaworld_scene.json"  # in a dataset lerobot-pad-collect-metaworld wrote


def scene_record(root: Path) -> str | None:
    """The scene the dataset at `root` records for its demos; None when it records none (a dataset that
    lerobot-pad-collect-metaworld did not write, or wrote before scenes were recorded)."""
    path = Path(root) / SCENE_FILE
    return json.loads(path.read_text())["scene"] if path.is_file() else None


def recorded_scene(root: Path) -> str:
    """The scene the demos of the Meta-World dataset at `root` were recorded in ("default" for one without
    a record: every dataset collected before scenes existed)."""
    return scene_record(root) or "default"


def common_scene(roots: Sequence[Path]) -> str | None:
    """The scene that the datasets at `roots` which record one all record (None: none records one), for a
    dataset made from them.

    Raises:
        ValueError: Two of them record different scenes: their frames are different pictures.
    """
    found = {str(root): scene for root in roots if (scene := scene_record(root)) is not None}
    if len(set(found.values())) > 1:
        listed = ", ".join(f"{root} ({scene})" for root, scene in found.items())
        raise ValueError(f"the datasets were rendered in different scenes: {listed}; collect them in one "
                         "(lerobot-pad-collect-metaworld --scene)")
    return next(iter(found.values()), None)


def record_scene(root: Path, scene: str) -> Path:
    """Writes, in one step, that the dataset at `root` holds demos recorded in `scene`."""
    return write_text(Path(root) / SCENE_FILE, json.dumps({"scene": scene}) + "\n")


def apply_scene(env: Any, scene: str) -> None:
    """Makes LeRobot's MetaworldEnv `env` render `scene` from its first render on ("default": as it is).

    Raises:
        ValueError: `scene` is not one of SCENES.
        RuntimeError: `env` has rendered already (its render context was made for the env's own scene).
    """
    if scene not in SCENES:
        raise ValueError(f"unknown scene {scene!r}; choose among {', '.join(SCENES)}")
    base = compat.metaworld_base_env(env)
    if scene == "default" or getattr(base, "_lerobot_pad_scene", None) == scene:
        return
    import mujoco

    renderer = base.mujoco_renderer
    if renderer._viewers:
        raise RuntimeError(f"the {scene} scene must be set before the env's first render: it rendered already")
    base.model.vis.quality.offsamples = 0  # read when the render context is made, at the first render
    make_viewer = renderer._get_viewer

    def viewer_of_scene(render_mode: str | None) -> Any:
        viewer = make_viewer(render_mode)
        if render_mode != "human":
            viewer.scn.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
            viewer.scn.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
        return viewer

    renderer._get_viewer = viewer_of_scene  # the renderer looks its viewer up at every render
    base._lerobot_pad_scene = scene


@contextlib.contextmanager
def metaworld_scene(scene: str) -> Iterator[None]:
    """While open, every LeRobot MetaworldEnv renders `scene` (set on its first reset, before it renders)."""
    if scene not in SCENES:
        raise ValueError(f"unknown scene {scene!r}; choose among {', '.join(SCENES)}")
    env_class = compat.MetaworldEnv
    reset = env_class.reset

    def reset_in_scene(self, *args, **kwargs):
        apply_scene(self, scene)
        return reset(self, *args, **kwargs)

    env_class.reset = reset_in_scene
    try:
        yield
    finally:
        env_class.reset = reset
