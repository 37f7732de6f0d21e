"""How LeRobot's Meta-World env renders its camera: the env's own scene, a fast one, or a fast one in another
place (other colours, a moved camera).

The env's scene (a 4096 shadow map, 4x multisampling, reflections) makes every render of the 480x480
camera cost a few hundred milliseconds of CPU under Mesa's software EGL, and rendering dominates a CPU
evaluation: lerobot-eval renders every step, and a failed episode runs 500 of them. The fast scene turns
shadows, reflections and multisampling off (`benchmarks/bench_scene.py` prints every scene's cost). Its
pictures differ (no shadows, harder edges), so a policy is evaluated in the scene its demos were recorded in:
`lerobot-pad-collect-metaworld --scene fast` and `lerobot-pad-eval --scene=fast`.

Two more scenes are the fast one moved to another place, for demos recorded in one domain and a policy
deployed in another (docs/experiments/video_shift.md):

- "fast_recolored": the table, the floor and the retaining walls tinted (their materials' colours, which
  multiply their textures) and the sky behind them darkened (its texture);
- "fast_moved_camera": the camera turned 12 degrees about the vertical axis through the table top's centre
  (it keeps the table's centre where it was in the picture and shows the rest from the side).

Both change the MuJoCo model before the env's first render and nothing the physics reads, so an episode
starts in the same state in every scene (the same seed, the same objects and goal): episodes pair across
scenes. They render at the fast scene's cost.
"""

from __future__ import annotations

import contextlib
import json
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from lerobot_pad import compat
from lerobot_pad.atomic import write_text

SCENE_FILE = Path("meta") / "metaworld_scene.json"  # in a dataset lerobot-pad-collect-metaworld wrote
TABLE_TOP_CENTER = (0.0, 0.6, 0.0)  # Meta-World's table top (body tablelink), the same in every task


@dataclass(frozen=True)
class SceneSpec:
    """What a named scene changes in LeRobot's Meta-World env, all of it before the first render.

    Attributes:
        fast_render: Shadows, reflections and multisampling off.
        material_tints: (material, RGB) pairs: the material's colour, which multiplies its texture. Materials
            a task's model lacks are skipped (two tasks have no retaining walls); every task has the others.
        required_materials: Materials the model must have, or the scene is refused.
        skybox_tint: RGB multiplying the skybox texture (the background behind the table), or None.
        camera_yaw_degrees: The env's camera turned by this angle about the vertical axis through the table
            top's centre (TABLE_TOP_CENTER); 0 leaves it where LeRobot puts it.
    """

    fast_render: bool = False
    material_tints: tuple[tuple[str, tuple[float, float, float]], ...] = ()
    required_materials: tuple[str, ...] = ()
    skybox_tint: tuple[float, float, float] | None = None
    camera_yaw_degrees: float = 0.0

    def record(self) -> dict[str, Any]:
        """The scene's changes as JSON-ready values (written beside its name in a dataset's scene file)."""
        record = asdict(self)
        record["material_tints"] = {name: list(rgb) for name, rgb in self.material_tints}
        record["required_materials"] = list(self.required_materials)
        return record


SCENE_SPECS: dict[str, SceneSpec] = {
    "default": SceneSpec(),
    "fast": SceneSpec(fast_render=True),
    "fast_recolored": SceneSpec(
        fast_render=True,
        material_tints=(("table_wood", (0.35, 0.55, 1.0)), ("basic_floor", (0.3, 0.8, 0.3)),
                        ("wall_metal", (1.0, 0.4, 0.3))),
        required_materials=("table_wood", "basic_floor"),
        skybox_tint=(0.35, 0.35, 0.6),
    ),
    "fast_moved_camera": SceneSpec(fast_render=True, camera_yaw_degrees=12.0),
}
SCENES = tuple(SCENE_SPECS)


def _check_scene(scene: str) -> SceneSpec:
    if scene not in SCENE_SPECS:
        raise ValueError(f"unknown scene {scene!r}; choose among {', '.join(SCENES)}")
    return SCENE_SPECS[scene]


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


def record_scene(root: Path, scene: str, robot_scene: str | None = None) -> Path:
    """Writes, in one step, that the dataset at `root` holds demos recorded in `scene`, with what the scene
    changes (`SceneSpec.record`), so that the dataset says which domain its frames show; for a co-training
    mixture of robot demos from one scene and video from `scene`, also the robot demos' `robot_scene`."""
    record = {"scene": scene, "changes": _check_scene(scene).record()}
    if robot_scene is not None:
        record |= {"robot_scene": robot_scene, "robot_changes": _check_scene(robot_scene).record()}
    return write_text(Path(root) / SCENE_FILE, json.dumps(record) + "\n")


def apply_scene(env: Any, scene: str) -> None:
    """Makes LeRobot's MetaworldEnv `env` render `scene` from its first render on ("default": as it is).

    Raises:
        ValueError: `scene` is not one of SCENES, or the env's model lacks a material the scene recolours.
        RuntimeError: `env` has rendered already (its render context was made for the env's own scene), or
            it renders another scene already.
    """
    spec = _check_scene(scene)
    base = compat.metaworld_base_env(env)
    applied = getattr(base, "_lerobot_pad_scene", None)
    if applied == scene or (scene == "default" and applied is None):
        return
    if applied is not None:
        raise RuntimeError(f"the env renders the {applied} scene already; make a new env for the {scene} scene")
    renderer = base.mujoco_renderer
    if renderer._viewers:
        raise RuntimeError(f"the {scene} scene must be set before the env's first render: it rendered already")
    _recolor(base.model, spec, scene)
    if spec.camera_yaw_degrees:
        _turn_camera(base.model, _camera_id(base), spec.camera_yaw_degrees)
    if spec.fast_render:
        _render_fast(base)
    base._lerobot_pad_scene = scene


def _render_fast(base: Any) -> None:
    """Shadows, reflections and multisampling off in every offscreen viewer `base`'s renderer makes."""
    import mujoco

    renderer = base.mujoco_renderer
    base.model.vis.quality.offsamples = 0  # read when the render context is made, at the first render
    make_viewer = renderer._get_viewer

    def viewer_of_scene(render_mode: str | None) -> Any:
        viewer = make_viewer(render_mode)
        if render_mode != "human":
            viewer.scn.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
            viewer.scn.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
        return viewer

    renderer._get_viewer = viewer_of_scene  # the renderer looks its viewer up at every render


def _recolor(model: Any, spec: SceneSpec, scene: str) -> None:
    """Tints `model`'s materials and skybox as `spec` says (textures are uploaded at the first render)."""
    import mujoco

    materials = {mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_MATERIAL, i): i for i in range(model.nmat)}
    missing = [name for name in spec.required_materials if name not in materials]
    if missing:
        raise ValueError(f"the {scene} scene recolours the materials {', '.join(missing)}, which this Meta-World "
                         "model lacks; use the fast scene for this task")
    for name, rgb in spec.material_tints:
        if name in materials:
            model.mat_rgba[materials[name], :3] = rgb
    if spec.skybox_tint is not None:
        for texture in np.flatnonzero(model.tex_type == mujoco.mjtTexture.mjTEXTURE_SKYBOX):
            start = int(model.tex_adr[texture])
            channels = int(model.tex_nchannel[texture])
            size = int(model.tex_height[texture]) * int(model.tex_width[texture]) * channels
            pixels = model.tex_data[start:start + size].reshape(-1, channels).astype(np.float64)
            pixels[:, :3] *= spec.skybox_tint
            model.tex_data[start:start + size] = np.round(pixels).astype(np.uint8).reshape(-1)


def _camera_id(base: Any) -> int:
    """The id of the model camera `base` renders its observation from (LeRobot's corner2)."""
    import mujoco

    renderer = base.mujoco_renderer
    camera_id = renderer.camera_id
    if camera_id is None and renderer.camera_name is not None:
        camera_id = mujoco.mj_name2id(base.model, mujoco.mjtObj.mjOBJ_CAMERA, renderer.camera_name)
    if camera_id is None or camera_id < 0:
        raise ValueError("the env renders from no model camera (a free camera), which a moved-camera scene "
                         "cannot turn; build LeRobot's MetaworldEnv with a named camera (corner2)")
    if base.model.cam_bodyid[camera_id] != 0 or base.model.cam_mode[camera_id] != mujoco.mjtCamLight.mjCAMLIGHT_FIXED:
        raise ValueError("a moved-camera scene turns a fixed camera of the world body, and the env renders from "
                         "one that moves with a body; render from LeRobot's corner2 camera")
    return int(camera_id)


def _turn_camera(model: Any, camera: int, yaw_degrees: float) -> None:
    """Turns `model`'s fixed camera `camera` by `yaw_degrees` about the vertical axis through the table
    top's centre: its position orbits that axis and its orientation turns with it."""
    import mujoco

    turn = np.zeros(4)
    mujoco.mju_axisAngle2Quat(turn, np.array([0.0, 0.0, 1.0]), np.deg2rad(yaw_degrees))
    rotation = np.zeros(9)
    mujoco.mju_quat2Mat(rotation, turn)
    center = np.asarray(TABLE_TOP_CENTER)
    model.cam_pos[camera] = center + rotation.reshape(3, 3) @ (model.cam_pos[camera] - center)
    orientation = np.zeros(4)
    mujoco.mju_mulQuat(orientation, turn, model.cam_quat[camera].copy())
    model.cam_quat[camera] = orientation


@contextlib.contextmanager
def metaworld_scene(scene: str) -> Iterator[None]:
    """While open, every LeRobot MetaworldEnv renders `scene` (set on its first reset, before it renders)."""
    _check_scene(scene)

    def in_scene(reset: Callable[..., Any]) -> Callable[..., Any]:
        def reset_in_scene(self, *args, **kwargs):
            apply_scene(self, scene)
            return reset(self, *args, **kwargs)

        return reset_in_scene

    with compat.patched("metaworld_scene", in_scene):  # MetaworldEnv.reset (compat.PATCH_POINTS)
        yield
