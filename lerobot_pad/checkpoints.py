"""What a PAD checkpoint holds and how it meets a dataset: shape checks, adaptation, the model card.

    evaluation : a checkpoint whose tensors do not fit the policy built for the env stops with the
                 features to blame (`check_checkpoint_shapes`)
    old files  : a checkpoint whose config.json predates position_layout keeps its rows-first position
                 table, one that predates timestep_conditioning its summed conditioning (`keep_legacy_settings`)
    fine-tuning: `lerobot-train --policy.path=<ckpt>` on a dataset; the tensors whose shapes match are
                 loaded, the others (a new state or action size: pose layers) keep their fresh
                 initialisation (zero-initialised pose layers, as the paper), and one log line says which
                 (`load_matching_tensors`); `dataset_fingerprint` tells another dataset from the same one
    Hub        : the model card text (`model_card_text`)
"""

from __future__ import annotations

import hashlib
import json
import logging
from dataclasses import replace
from pathlib import Path

import torch
from lerobot.configs.types import FeatureType
from safetensors import safe_open
from safetensors.torch import load_file
from torch import nn

from lerobot_pad.compat import dataset_to_policy_features

PAPER = "Prediction with Action: Visual Policy Learning via Joint Denoising Process (Guo et al., NeurIPS 2024)"
PAPER_URL = "https://arxiv.org/abs/2411.18179"
BIBTEX = (
    "@inproceedings{guo2024pad,\n  title={Prediction with Action: Visual Policy Learning via Joint Denoising "
    "Process},\n  author={Guo, Yanjiang and Hu, Yucheng and Zhang, Jianke and Wang, Yen-Jen and Chen, Xiaoyu "
    "and Lu, Chaochao and Chen, Jianyu},\n  booktitle={NeurIPS},\n  year={2024}\n}"
)


def dataset_fingerprint(meta, keys: tuple[str, ...]) -> str:
    """A short hash of a dataset's identity: repo id, frame count and the statistics of `keys`."""
    digest = hashlib.sha256(f"{meta.repo_id}|{meta.total_frames}".encode())
    for key in keys:
        for name, value in sorted((meta.stats or {}).get(key, {}).items()):
            digest.update(f"{key}.{name}".encode())
            digest.update(torch.as_tensor(value, dtype=torch.float64).numpy().tobytes())
    return digest.hexdigest()[:16]


def _shapes(model_file: str | Path) -> dict[str, tuple[int, ...]]:
    try:
        with safe_open(str(model_file), framework="pt") as f:
            return {key: tuple(f.get_slice(key).get_shape()) for key in f.keys()}  # noqa: SIM118
    except Exception as error:  # safetensors' SafetensorError names neither the file nor the cause
        raise unreadable(model_file, error) from error


def unreadable(model_file: str | Path, error: Exception) -> ValueError:
    """The error of a model.safetensors that does not load: the file, its size, the likely cause, the fix."""
    path = Path(model_file)
    size = f"{path.stat().st_size} bytes" if path.is_file() else "missing"
    return ValueError(
        f"{path} ({size}) is not a readable safetensors file: {error}. It is probably truncated or corrupt (an "
        "interrupted copy, download or save): copy or download the checkpoint again, or save it anew."
    )


def check_checkpoint_shapes(model: nn.Module, model_file: str | Path, features: dict[str, tuple]) -> None:
    """Stops with the features to blame when a checkpoint's tensors do not fit the policy built.

    features: {feature key: shape} the policy was built for, named in the message.
    """
    expected = model.state_dict()
    bad = [
        (key, shape, tuple(expected[key].shape))
        for key, shape in _shapes(model_file).items()
        if key in expected and shape != tuple(expected[key].shape)
    ]
    if not bad:
        return
    trained = ""
    config_file = Path(model_file).with_name("config.json")
    if config_file.is_file():
        cfg = json.loads(config_file.read_text())
        shapes = {k: v.get("shape") for k, v in {**cfg.get("input_features", {}), **cfg.get("output_features", {})}.items()}
        trained = f" The checkpoint was trained with features {shapes}."
    logging.error("Checkpoint tensors that do not fit: %s", bad)
    raise ValueError(
        f"This checkpoint does not fit the features it is loaded for ({features}): {len(bad)} tensors differ, "
        f"e.g. {bad[0][0]} {bad[0][1]} in the checkpoint vs {bad[0][2]} here.{trained} The state or action "
        "size of the dataset / env differs from the one it was trained on: evaluate it on the same robot, "
        "fine-tune it on this robot's data with lerobot-train --policy.path=<checkpoint>, or train a new "
        "policy for this one."
    )


def load_matching_tensors(model: nn.Module, model_file: str | Path, device: str) -> tuple[list[str], list[str]]:
    """Loads every tensor of the checkpoint whose name and shape match; returns (loaded, initialised).

    `initialised` are the model's tensors the checkpoint did not fill (absent or of another shape): they
    keep the model's fresh initialisation.
    """
    try:
        state = load_file(str(model_file), device=device)
    except Exception as error:
        raise unreadable(model_file, error) from error
    own = model.state_dict()
    matching = {k: v for k, v in state.items() if k in own and tuple(v.shape) == tuple(own[k].shape)}
    model.load_state_dict(matching, strict=False)
    initialised = [k for k in own if k not in matching]
    return sorted(matching), initialised


def summarize(names: list[str]) -> str:
    """'model.pose_embed.0 (weight, bias), ...': tensor names grouped by their module."""
    groups: dict[str, list[str]] = {}
    for name in names:
        module, _, leaf = name.rpartition(".")
        groups.setdefault(module or name, []).append(leaf)
    return ", ".join(f"{m} ({', '.join(leaves)})" for m, leaves in groups.items()) or "nothing"


def model_card_text(config) -> str:
    """The PAD section of the model card (LeRobot's card follows it)."""
    c = config
    encoder = f"{c.image_encoder}" + (f" ({c.vae})" if c.image_encoder == "sd-vae" else "")
    targets = "actions" if c.pose_target == "action" else "robot poses"
    return (
        f"\n# PAD policy ({c.model_size})\n\n"
        f"This is a **PAD** policy: {PAPER}, {PAPER_URL}. One Diffusion Transformer denoises "
        f"{c.n_future_frames} future image latents (every {c.frame_interval} frames) and the future {targets} "
        "jointly, conditioned on the current image, the current pose and the language instruction.\n\n"
        f"- DiT: depth {c.depth}, hidden {c.hidden_size}, heads {c.num_heads}, patch {c.patch_size}\n"
        f"- Image encoder: {encoder}\n"
        f"- Text encoder: {c.text_encoder} (frozen, loaded by name, not stored here)\n"
        "- Trained with lerobot_policy_pad (`pip install lerobot_policy_pad`); load with "
        "`PadPolicy.from_pretrained(<repo id>)` or `lerobot-eval --policy.path=<repo id>`.\n\n"
        f"```bibtex\n{BIBTEX}\n```\n"
    )


def keep_legacy_settings(policy, model_file: str) -> None:
    """Settings a checkpoint's config.json predates, so that its weights run as they were trained (the
    file is read once):
    - no position_layout (lerobot-pad 0.1): the rows-first sin-cos table it learned;
    - noise_levels "independent" and no timestep_conditioning (before 0.5): the summed conditioning.
    A shared-noise checkpoint fine-tuned with independent levels starts per modality."""
    config_file = Path(model_file).with_name("config.json")
    if not config_file.is_file():
        return
    written = json.loads(config_file.read_text())
    if "position_layout" not in written:
        logging.warning("PAD: %s predates position_layout: using its rows-first position table.", config_file)
        policy.config.position_layout = "rows_first"
        for model in _denoisers(policy):
            model.use_position_layout("rows_first")
    independent = policy.config.noise_levels == written.get("noise_levels") == "independent"
    if independent and "timestep_conditioning" not in written:
        logging.warning("PAD: %s predates timestep_conditioning: its tokens keep the summed conditioning.", config_file)
        policy.config.timestep_conditioning = "summed"
        for model in _denoisers(policy):
            model.spec = replace(model.spec, timestep_conditioning="summed")
    policy.spec = policy.diffusion.spec = policy.model.spec


def _denoisers(policy) -> list:
    """The policy's denoiser and its weights' average, if it keeps one."""
    return [policy.model, *([policy.ema.module] if policy.ema is not None else [])]


def feature_shapes(config) -> dict[str, tuple]:
    """{feature key: shape} of a PadConfig's input and output features."""
    return {k: tuple(v.shape) for k, v in {**config.input_features, **config.output_features}.items()}


def take_dataset_features(config, dataset_meta) -> None:
    """A config loaded from a checkpoint takes the sizes of the dataset it is fine-tuned on (LeRobot's
    make_policy keeps a checkpoint's input features): a new state or action size means new pose layers."""
    features = dataset_to_policy_features(dataset_meta.features)
    for own in (config.input_features, config.output_features):
        for key, feature in list(own.items()):
            new = features.get(key)
            if new is not None and new.type is feature.type and tuple(new.shape) != tuple(feature.shape):
                if feature.type is not FeatureType.VISUAL:  # images are resized by the encoder anyway
                    logging.info("PAD: %s has shape %s in the dataset (the checkpoint: %s)", key,
                                 tuple(new.shape), tuple(feature.shape))
                own[key] = new
