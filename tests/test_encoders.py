"""The pretrained-encoder paths (SD-VAE, CLIP, sentence models) with tiny random models saved in their
real on-disk formats, since the real weights cannot be downloaded here."""

from __future__ import annotations

import json

import pytest
import torch
from conftest import observation, tiny_config, tiny_stats, train_batch

from lerobot_pad import PadPolicy
from lerobot_pad.model.text_encoders import load_text_encoder, resolve_text_encoder


@pytest.fixture(scope="module")
def tiny_vae_dir(tmp_path_factory):
    from diffusers import AutoencoderKL

    torch.manual_seed(0)
    vae = AutoencoderKL(
        in_channels=3,
        out_channels=3,
        down_block_types=("DownEncoderBlock2D", "DownEncoderBlock2D"),
        up_block_types=("UpDecoderBlock2D", "UpDecoderBlock2D"),
        block_out_channels=(8, 16),
        layers_per_block=1,
        latent_channels=4,
        norm_num_groups=4,
        sample_size=32,
        scaling_factor=0.18215,
    )
    path = tmp_path_factory.mktemp("vae") / "tiny-sd-vae"
    vae.save_pretrained(path)  # config.json + diffusion_pytorch_model.safetensors, as stabilityai/sd-vae-ft-mse
    return path


@pytest.fixture(scope="module")
def tiny_clip_dir(tmp_path_factory):
    from transformers import CLIPTextConfig, CLIPTextModelWithProjection, CLIPTokenizer

    path = tmp_path_factory.mktemp("clip") / "tiny-clip"
    path.mkdir()
    # A minimal byte-level BPE vocabulary: every letter with and without the end-of-word marker.
    letters = "abcdefghijklmnopqrstuvwxyz"
    vocab = {"<|startoftext|>": 0, "<|endoftext|>": 1}
    for ch in letters:
        vocab[ch] = len(vocab)
        vocab[ch + "</w>"] = len(vocab)
    (path / "vocab.json").write_text(json.dumps(vocab))
    (path / "merges.txt").write_text("#version: 0.2\n")
    CLIPTokenizer(str(path / "vocab.json"), str(path / "merges.txt")).save_pretrained(path)
    torch.manual_seed(0)
    config = CLIPTextConfig(
        vocab_size=len(vocab), hidden_size=32, intermediate_size=64, num_hidden_layers=2,
        num_attention_heads=2, max_position_embeddings=77, projection_dim=24,
        bos_token_id=0, eos_token_id=1, pad_token_id=1,
    )
    CLIPTextModelWithProjection(config).save_pretrained(path)
    return path


def test_sd_vae_path(tiny_vae_dir, tmp_path):
    config = tiny_config(image_encoder="sd-vae", vae=str(tiny_vae_dir), image_size=32)
    policy = PadPolicy(config, dataset_stats=tiny_stats())
    encoder = policy.encoders.image
    assert (encoder.latent_channels, encoder.latent_size) == (4, 16)  # 2 blocks: downsampling x2
    assert policy.spec.image_tokens == (16 // 4) ** 2
    assert not policy.diffusion.clip["image"]  # VAE latents are not bounded to [-1, 1]
    loss, _ = policy.forward(train_batch(config))
    assert torch.isfinite(loss)
    prediction = policy.predict(observation(config))
    frames = policy.decode_frames(prediction)
    assert frames.shape == (2, config.n_future_frames, 3, 32, 32)
    # latents are scaled by the VAE's scaling factor
    image = torch.rand(1, 3, 32, 32)
    raw = encoder.vae.encode(image * 2 - 1).latent_dist.mode()
    torch.testing.assert_close(encoder.encode(image), raw * 0.18215)
    # the frozen VAE is named in the checkpoint, not stored in it
    policy.save_pretrained(tmp_path)
    from safetensors import safe_open

    with safe_open(tmp_path / "model.safetensors", "pt") as f:
        assert not [k for k in f.keys() if "vae" in k or "encoder" in k]  # noqa: SIM118
    reloaded = PadPolicy.from_pretrained(tmp_path)
    assert reloaded.config.vae == str(tiny_vae_dir)


def test_clip_text_encoder(tiny_clip_dir):
    encoder = load_text_encoder(str(tiny_clip_dir), max_length=77)
    assert encoder.is_clip and encoder.dim == 24
    emb = encoder(["open the door", "close the drawer", "open the door"])
    assert emb.shape == (3, 24)
    torch.testing.assert_close(emb[0], emb[2])
    assert not torch.allclose(emb[0], emb[1])
    # the projected text embedding, as CLIP defines it
    tokens = encoder.tokenizer(["open the door"], return_tensors="pt")
    expected = encoder.model(**tokens).text_embeds[0]
    torch.testing.assert_close(emb[0], expected)

    config = tiny_config(text_encoder=str(tiny_clip_dir))
    policy = PadPolicy(config, dataset_stats=tiny_stats())
    assert policy.spec.text_dim == 24
    assert torch.isfinite(policy.forward(train_batch(config))[0])


def test_offline_sentence_model_is_the_cpu_default():
    config = tiny_config()
    assert config.text_encoder == "sentence-transformers/all-MiniLM-L6-v2"
    path = resolve_text_encoder(config.text_encoder)
    assert path.endswith("model") and (__import__("pathlib").Path(path) / "config.json").is_file()
    encoder = load_text_encoder(config.text_encoder, 77)
    assert not encoder.is_clip and encoder.dim == 384
    emb = torch.nn.functional.normalize(encoder(["open the door", "open the gate", "pick up the red block"]), dim=-1)
    # a real sentence model: paraphrases are closer than unrelated instructions
    assert emb[0] @ emb[1] > emb[0] @ emb[2]


def test_paper_sizes_default_to_the_paper_encoders():
    from lerobot_pad.configuration_pad import PadConfig

    config = PadConfig(model_size="XL/2", device="cpu")
    assert (config.depth, config.hidden_size, config.num_heads, config.patch_size) == (28, 1152, 16, 2)
    assert config.image_encoder == "sd-vae" and config.vae == "stabilityai/sd-vae-ft-mse"
    assert config.image_size == 256
    assert config.text_encoder == "openai/clip-vit-base-patch32"
    assert config.num_inference_steps == 10  # the small-data default; the paper's 75: its config file
    overridden = PadConfig(model_size="B/2", depth=3, patch_size=4, device="cpu")
    assert (overridden.depth, overridden.hidden_size, overridden.num_heads, overridden.patch_size) == (3, 768, 12, 4)
