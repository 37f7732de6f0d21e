"""Checkpoints (save / load / Hub upload contents) and the messages bad input gets."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from conftest import observation, randomize, tiny_config, tiny_features, tiny_stats
from lerobot.configs.policies import PreTrainedConfig
from lerobot.configs.types import FeatureType, PolicyFeature

from lerobot_pad import PadConfig, PadPolicy


def test_save_load_gives_identical_actions(make_policy, tmp_path):
    policy = randomize(make_policy(n_action_steps=1))
    for _ in range(7):
        policy.update()
    policy.save_pretrained(tmp_path)
    assert {"config.json", "model.safetensors"} <= {p.name for p in tmp_path.iterdir()}
    reloaded = PadPolicy.from_pretrained(tmp_path)
    assert int(reloaded.optimizer_steps) == 7  # the loss ramp continues where it was
    torch.testing.assert_close(reloaded.state_stats.max, policy.state_stats.max)
    obs = observation(policy.config)
    policy.eval()
    for _ in range(2):
        torch.manual_seed(42)
        expected = policy.select_action(obs)
        torch.manual_seed(42)
        got = reloaded.select_action(obs)
        torch.testing.assert_close(got, expected, rtol=0, atol=0)
    torch.manual_seed(7)
    assert not torch.equal(reloaded.select_action(obs), expected)  # the seed matters (control)


def test_checkpoint_holds_only_trained_weights(make_policy, tmp_path):
    policy = make_policy()
    policy.save_pretrained(tmp_path)
    from safetensors import safe_open

    with safe_open(tmp_path / "model.safetensors", "pt") as f:
        keys = set(f.keys())  # noqa: SIM118
    assert keys and all(k.split(".")[0] in {"diffusion", "optimizer_steps", "state_stats", "action_stats"} for k in keys)
    n_trained = sum(p.numel() for p in policy.parameters())
    assert n_trained == sum(p.numel() for p in policy.model.parameters())
    config = json.loads((tmp_path / "config.json").read_text())
    assert config["type"] == "pad" and config["text_encoder"] == "sentence-transformers/all-MiniLM-L6-v2"


def test_mismatched_state_size_when_loading_a_checkpoint(make_policy, tmp_path):
    make_policy().save_pretrained(tmp_path)
    config = PreTrainedConfig.from_pretrained(tmp_path)
    inputs, outputs = tiny_features(state_dim=7)
    config.input_features = inputs
    with pytest.raises(ValueError, match=r"does not fit.*state or action size"):
        PadPolicy.from_pretrained(tmp_path, config=config)


def test_mismatched_action_size_when_loading_a_checkpoint(make_policy, tmp_path):
    make_policy().save_pretrained(tmp_path)
    config = PreTrainedConfig.from_pretrained(tmp_path)
    config.output_features = tiny_features(action_dim=6)[1]
    with pytest.raises(ValueError, match=r"trained with features .*'action': \[3\]"):
        PadPolicy.from_pretrained(tmp_path, config=config)


def test_env_state_of_other_size_is_refused_at_execution(make_policy):
    policy = make_policy()
    obs = observation(policy.config)
    obs["observation.state"] = torch.zeros(2, 9)
    with pytest.raises(ValueError, match="observation.state has size 9 but this policy was built for 4"):
        policy.select_action(obs)


@pytest.mark.parametrize(
    ("drop", "message"),
    [
        ("observation.image", "no camera image feature"),
        ("observation.state", "no observation.state feature"),
        ("action", "no action feature"),
    ],
)
def test_dataset_missing_a_feature(drop, message):
    inputs, outputs = tiny_features()
    inputs.pop(drop, None)
    outputs.pop(drop, None)
    config = tiny_config(input_features=inputs, output_features=outputs)
    with pytest.raises(ValueError, match=message):
        PadPolicy(config)


def test_image_of_unexpected_channels():
    inputs, outputs = tiny_features(image_shape=(1, 24, 24))
    with pytest.raises(ValueError, match=r"1 channels.*RGB.*extra_feature"):
        PadPolicy(tiny_config(input_features=inputs, output_features=outputs))


def test_every_camera_is_seen_unless_one_is_chosen():
    inputs, outputs = tiny_features()
    inputs["observation.images.wrist"] = PolicyFeature(FeatureType.VISUAL, (3, 24, 24))
    both = PadPolicy(tiny_config(input_features=inputs, output_features=outputs))
    assert both.config.cameras == ["observation.image", "observation.images.wrist"] and both.spec.cameras == 2
    policy = PadPolicy(tiny_config(input_features=inputs, output_features=outputs, image_feature="observation.images.wrist"))
    assert policy.config.camera_keys == ["observation.images.wrist"] and policy.spec.cameras == 1
    with pytest.raises(ValueError, match=r"--policy.cameras: \['observation.images.top'\] not among"):
        PadPolicy(tiny_config(input_features=inputs, output_features=outputs, cameras=["observation.images.top"]))
    with pytest.raises(ValueError, match="predicted_cameras"):
        PadPolicy(tiny_config(input_features=inputs, output_features=outputs, predicted_cameras=["observation.images.top"]))


def test_unknown_model_size():
    with pytest.raises(ValueError, match=r"Unknown PAD model_size 'XXL/2'.*'tiny'"):
        PadConfig(model_size="XXL/2", device="cpu")


def test_patch_tokens_wider_than_the_hidden_size_are_flagged(caplog):
    inputs, outputs = tiny_features(image_shape=(3, 32, 32))
    with caplog.at_level("WARNING"):
        PadPolicy(PadConfig(model_size="tiny", input_features=inputs, output_features=outputs, device="cpu"))
    assert "hidden_size" not in caplog.text  # the tiny preset: 4 x 3 x 2^2 = 48 numbers per token, hidden 128
    with caplog.at_level("WARNING"):
        PadPolicy(PadConfig(model_size="tiny", patch_size=4, input_features=inputs, output_features=outputs,
                            device="cpu"))
    assert "carries 192 numbers" in caplog.text and "smaller patch_size or a larger hidden_size" in caplog.text


def test_text_encoder_that_cannot_be_loaded_offline():
    with pytest.raises(RuntimeError, match=r"Could not load the text encoder 'someone/not-cached'.*--policy.text_encoder"):
        PadPolicy(tiny_config(text_encoder="someone/not-cached"), dataset_stats=tiny_stats())


def test_vae_that_cannot_be_loaded_offline():
    with pytest.raises(RuntimeError, match=r"Could not load the SD-VAE.*--policy.image_encoder=pixels"):
        PadPolicy(tiny_config(image_encoder="sd-vae", vae="someone/not-cached-vae"))


def test_executor_without_stats_says_so(make_policy):
    policy = make_policy(stats=False)
    with pytest.raises(ValueError, match="no normalisation statistics"):
        policy.unnormalize_state(torch.zeros(4))


def test_hub_upload_contents(make_policy, tmp_path, monkeypatch):
    """What `--policy.repo_id=... --policy.push_to_hub=true` would upload, without network."""
    from huggingface_hub import HfApi
    from lerobot.configs.default import DatasetConfig
    from lerobot.configs.train import TrainPipelineConfig

    from lerobot_pad.processor_pad import make_pad_pre_post_processors

    uploaded: dict[str, dict[str, bytes]] = {}

    class _Repo:
        repo_id = "user/pad_tiny"

    class _Commit:
        repo_url = type("U", (), {"url": "https://hub/user/pad_tiny"})()

    def fake_upload(self, *, repo_id, folder_path, allow_patterns=None, **kwargs):
        import fnmatch

        files = {}
        for path in Path(folder_path).rglob("*"):
            if path.is_file() and (allow_patterns is None or any(fnmatch.fnmatch(path.name, p) for p in allow_patterns)):
                files[str(path.relative_to(folder_path))] = path.read_bytes()
        uploaded.setdefault(repo_id, {}).update(files)
        return _Commit()

    monkeypatch.setattr(HfApi, "create_repo", lambda self, repo_id, **kw: _Repo())
    monkeypatch.setattr(HfApi, "upload_folder", fake_upload)
    from huggingface_hub import ModelCard

    monkeypatch.setattr(ModelCard, "validate", lambda self, *a, **k: None)  # a Hub API call

    policy = make_policy(repo_id="user/pad_tiny")
    cfg = TrainPipelineConfig(dataset=DatasetConfig(repo_id="local/pad_toy"), policy=policy.config)
    policy.push_model_to_hub(cfg)
    pre, post = make_pad_pre_post_processors(policy.config, dataset_stats=tiny_stats())
    pre.push_to_hub("user/pad_tiny")
    post.push_to_hub("user/pad_tiny")

    files = uploaded["user/pad_tiny"]
    assert {"config.json", "model.safetensors", "README.md", "train_config.json"} <= set(files)
    assert {"policy_preprocessor.json", "policy_postprocessor.json"} <= set(files)
    assert any(name.endswith(".safetensors") and "normalizer" in name for name in files)
    card = files["README.md"].decode()
    assert "- arxiv:2411.18179" in card and "- pad" in card  # the Hub tags link the paper
    from lerobot.policies.pretrained import PreTrainedPolicy

    if hasattr(PreTrainedPolicy, "generate_model_card"):  # LeRobot lets the policy write its card (0.4.4)
        assert "Prediction with Action" in card
    assert json.loads(files["config.json"])["type"] == "pad"


def test_processors_carry_the_steps_lerobot_overrides():
    from lerobot_pad.processor_pad import make_pad_pre_post_processors

    pre, post = make_pad_pre_post_processors(tiny_config(), dataset_stats=tiny_stats())
    names = [step.get_config and type(step).__name__ for step in pre.steps]
    registry = {getattr(type(s), "_registry_name", None) for s in pre.steps} | {
        getattr(type(s), "_registry_name", None) for s in post.steps
    }
    assert names[0] == "RenameObservationsProcessorStep"
    assert {"rename_observations_processor", "device_processor", "normalizer_processor", "unnormalizer_processor"} <= registry


def test_a_checkpoint_of_lerobot_pad_0_1_keeps_its_position_table(make_policy, tmp_path):
    """0.1 wrote the 2-D sin-cos table rows first (DiT's halves swapped) and its config.json has no
    position_layout: loading one rebuilds that table, so the weights see the positions they learned."""
    from lerobot_pad.model.dit import sincos_2d

    old = randomize(make_policy(position_layout="rows_first"))
    old.save_pretrained(tmp_path / "old")
    config_file = tmp_path / "old" / "config.json"
    config = json.loads(config_file.read_text())
    del config["position_layout"]
    config_file.write_text(json.dumps(config))

    loaded = PadPolicy.from_pretrained(tmp_path / "old")
    assert loaded.config.position_layout == "rows_first" and loaded.spec.position_layout == "rows_first"
    grid = loaded.spec.latent_size // loaded.spec.patch_size
    torch.testing.assert_close(loaded.model.image_embed.pos[0], sincos_2d(loaded.spec.hidden_size, grid, "rows_first"))
    obs = observation(old.config)
    torch.manual_seed(0)
    expected = old.predict(obs).poses
    torch.manual_seed(0)
    torch.testing.assert_close(loaded.predict(obs).poses, expected)
    # A current checkpoint says its layout and keeps DiT's.
    new = randomize(make_policy())
    new.save_pretrained(tmp_path / "new")
    assert PadPolicy.from_pretrained(tmp_path / "new").config.position_layout == "dit"
