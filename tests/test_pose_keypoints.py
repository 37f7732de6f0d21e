"""Keypoints of the current frame in the pose token (config.pose_keypoints): where a thing is in the frame
reaches the pose token's input, the branch learns from the pose loss, checkpoints keep it, and 0 leaves the
paper's model as it was."""

from __future__ import annotations

import pytest
import torch
from conftest import observation, randomize, train_batch

from lerobot_pad import PadConfig, PadPolicy
from lerobot_pad.model.dit import CurrentFrameKeypoints


def _bright_spot_detector(kp: CurrentFrameKeypoints) -> CurrentFrameKeypoints:
    """Sets the weights of one-keypoint `kp` so that its feature map is the red channel, sharpened: the
    keypoint is the red spot."""
    with torch.no_grad():
        for conv in (kp.features[0], kp.features[2], kp.softmax.nets):
            conv.weight.zero_()
            conv.bias.zero_()
        centre = kp.features[0].weight.shape[-1] // 2
        kp.features[0].weight[0, 0, centre, centre] = 1.0  # red, as it is
        kp.features[2].weight[0, 0, centre, centre] = 1.0
        kp.softmax.nets.weight[0, 0] = 50.0  # a sharp softmax: its mean is the spot
    return kp


@pytest.mark.parametrize("row, col", [(3, 12), (10, 2), (0, 15)])
def test_the_keypoint_is_where_the_spot_is(row, col):
    size = 16
    frame = torch.zeros(1, 3, size, size)
    frame[0, 0, row, col] = 1.0
    xy = _bright_spot_detector(CurrentFrameKeypoints(channels=3, size=size, num_keypoints=1, width=2))(frame)
    assert xy.shape == (1, 2)
    expected = torch.tensor([[-1 + 2 * col / (size - 1), -1 + 2 * row / (size - 1)]])  # (x, y) in [-1, 1]
    torch.testing.assert_close(xy, expected, atol=0.02, rtol=0)


def test_the_pose_token_reads_the_keypoints_of_the_current_frame(make_policy):
    policy = randomize(make_policy(pose_keypoints=1)).eval()
    assert policy.model.spec.pose_keypoints == 1
    model = policy.model
    _bright_spot_detector(model.keypoints)
    seen = {}
    model.keypoints.register_forward_hook(lambda module, args, out: seen.update(frame=args[0], xy=out))
    obs = observation(policy.config, batch_size=1)
    torch.manual_seed(0)
    policy.predict(obs)
    # What the keypoints see is the current frame as the model gets it (encoded, at latent size), not a
    # noisy future frame.
    frame = seen["frame"]
    assert frame.shape == (1, 3, policy.config.image_size, policy.config.image_size)
    torch.testing.assert_close(frame, policy.encoders.image.encode(obs["observation.image"]))
    # Move a bright red spot: the pose token's input moves with it, and so does the plan.
    plans = []
    for col in (2, 13):
        bright = dict(obs, **{"observation.image": torch.zeros_like(obs["observation.image"])})
        h, w = bright["observation.image"].shape[-2:]
        bright["observation.image"][0, 0, h // 2 - 1 : h // 2 + 1, col * w // 16 : col * w // 16 + 2] = 1.0
        torch.manual_seed(0)
        plans.append((policy.predict(bright).poses, seen["xy"].clone()))
    (poses_left, xy_left), (poses_right, xy_right) = plans
    assert xy_right[0, 0] - xy_left[0, 0] > 0.5  # x moved right by most of the frame
    assert (poses_left - poses_right).abs().max() > 1e-4


def test_the_pose_loss_trains_the_keypoints_and_checkpoints_keep_them(make_policy, tmp_path):
    policy = randomize(make_policy(pose_keypoints=3))
    policy.train()
    loss, _ = policy.forward(train_batch(policy.config))
    loss.backward()
    grads = [p.grad for p in policy.model.keypoints.parameters()]
    assert all(g is not None for g in grads) and sum(g.abs().sum() for g in grads) > 0
    policy.eval()
    policy.save_pretrained(tmp_path)
    reloaded = PadPolicy.from_pretrained(tmp_path).eval()
    assert reloaded.config.pose_keypoints == 3
    for name, value in policy.model.keypoints.state_dict().items():
        torch.testing.assert_close(reloaded.model.keypoints.state_dict()[name], value)
    obs = observation(policy.config)
    torch.manual_seed(1)
    expected = policy.predict(obs).poses
    torch.manual_seed(1)
    torch.testing.assert_close(reloaded.predict(obs).poses, expected)


def test_no_keypoints_leaves_the_papers_pose_token(make_policy):
    plain = make_policy()
    assert not hasattr(plain.model, "keypoints")
    spec = plain.model.spec
    assert plain.model.pose_embed[0].in_features == spec.pose_target_dim + spec.pose_current_dim
    with_kp = make_policy(pose_keypoints=4)
    assert with_kp.model.pose_embed[0].in_features == spec.pose_target_dim + spec.pose_current_dim + 8


def test_negative_keypoints_are_refused():
    with pytest.raises(ValueError, match="pose_keypoints must be >= 0"):
        PadConfig(pose_keypoints=-1)
