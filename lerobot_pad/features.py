"""Dataset keys PAD reads beside LeRobot's own: which modalities a frame holds.

A frame of a co-training dataset says per modality whether it is padding: `pose_is_pad` True marks a
video-only frame (no robot pose, no action), `extra_is_pad` True a frame without the extra modality
(depth). A dataset without these keys holds every modality. The names end in `_is_pad` because LeRobot's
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
