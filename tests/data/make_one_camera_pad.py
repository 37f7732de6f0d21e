"""Writes tests/data/one_camera_pad.safetensors with lerobot-pad before several cameras (commit ccdbbb1)."""
import sys

import torch
from lerobot.configs.types import FeatureType, PolicyFeature
from safetensors.torch import save_file

from lerobot_pad import PadConfig, PadPolicy


def config():
    return PadConfig(
        input_features={"observation.image": PolicyFeature(FeatureType.VISUAL, (3, 24, 24)),
                        "observation.state": PolicyFeature(FeatureType.STATE, (4,))},
        output_features={"action": PolicyFeature(FeatureType.ACTION, (3,))},
        device="cpu", model_size="tiny", depth=2, hidden_size=32, num_heads=2, patch_size=4, image_size=16,
        n_future_frames=2, frame_interval=2, num_inference_steps=3, prediction_type="sample", pose_keypoints=2)

torch.manual_seed(0)
policy = PadPolicy(config()).eval()
for p in policy.diffusion.model.parameters():  # weights away from the zero init, so every path counts
    p.data.add_(torch.randn_like(p) * 0.05)
g = torch.Generator().manual_seed(1)
batch = {"observation.image": torch.rand(2, 3, 24, 24, generator=g),
         "observation.state": torch.rand(2, 4, generator=g) * 2 - 1, "task": ["pick", "place"]}
torch.manual_seed(2)
pred = policy.predict(batch)
tensors = {f"model.{k}": v.contiguous() for k, v in policy.diffusion.model.state_dict().items()}
tensors |= {"batch.image": batch["observation.image"], "batch.state": batch["observation.state"],
            "expected.poses": pred.poses, "expected.image_latents": pred.image_latents}
save_file(tensors, sys.argv[1])
print({k: tuple(v.shape) for k, v in tensors.items() if not k.startswith("model.")})
