"""Dataset keys PAD reads beside LeRobot's own: which modalities a frame holds.

A frame of a co-training dataset says per modality whether it is padding: `pose_is_pad` True marks a
video-only frame (no robot pose, no action), `extra_is_pad` True a frame without the extra modality
(depth), `<camera>_is_pad` True a frame without that camera's image (`camera_is_pad`). A dataset without these keys holds every modality. The names end in `_is_pad` because LeRobot's
processors pass such keys through to the policy (as complementary data) and leave them unnormalised,
like the `<key>_is_pad` masks of their own delta timestamps; they carry no "observation." prefix, so
LeRobot does not make them policy inputs.

This module imports nothing of the project: datasets/ (which writes the keys) and the policy (which
reads them) both depend on it.
"""

from __future__ import annotations

POSE_IS_PAD = "pose_is_pad"  # bool (1,) per frame: True = no robot pose / action in this frame
EXTRA_IS_PAD = "extra_is_pad"  # bool (1,) per frame: True = no extra modality (depth) in this frame
DEPTH = "observation.images.depth"  # the depth camera of Meta-World datasets, values in [0, 1]


def camera_is_pad(camera: str) -> str:
    """The flag of a camera missing from a frame: bool (1,), True = no image of `camera` in this frame
    (its pixels are filler). "observation.images.wrist" -> "wrist_is_pad", "observation.image" -> "image_is_pad"."""
    return camera.removeprefix("observation.images.").removeprefix("observation.") + "_is_pad"
