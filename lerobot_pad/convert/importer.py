"""A foreign checkpoint -> a PAD pretrained_model folder that lerobot-eval and lerobot-train load.

    file --(format module: sizes)--> PadConfig (file sizes + --policy.* overrides + features)
         --> PadPolicy(config, dataset_stats) --(format module: tensors)--> save_pretrained + processors
         --> <output>/ written atomically (a temp folder renamed into place)

Features. The foreign files hold no LeRobot features, so they come from, in this order: a LeRobot
dataset (`dataset_root` / `dataset_repo_id`: its features and statistics, so the folder is ready for
lerobot-eval), else `FeatureDefaults` (Meta-World as LeRobot's env gives it: one 3x480x480 camera
`observation.image`, observation.state 4, action 4; an authors' pose token sets the state size).
Without statistics the folder still loads, predicts and fine-tunes (`lerobot-train --policy.path=<dir>`
replaces the normaliser's statistics with the dataset's and PadPolicy loads the tensors that fit);
executing actions needs statistics, so evaluate after fine-tuning or import with a dataset.

Sizes. depth, hidden_size, patch_size, the latent grid and channels (hence image_encoder and
image_size), k, the pose and text sizes are read from the tensors. Heads are not in the weights: they
come from --policy.num_heads, else from the named model_size the sizes match (XL/2 ...), else from
the authors' args.model. Flags that contradict the file stop with a one-line error naming both shapes.
"""

from __future__ import annotations

import shutil
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import draccus
from lerobot.configs.types import FeatureType, PolicyFeature
from lerobot.utils.constants import ACTION, OBS_STATE

from lerobot_pad.configuration_pad import CPU_PRESETS, DEFAULT_CLIP, MODEL_SIZES, PAPER_SETTINGS, PadConfig
from lerobot_pad.convert import FORMATS, pad_authors
from lerobot_pad.convert import dit as dit_format
from lerobot_pad.convert.common import ConversionError, Report, load_checkpoint
from lerobot_pad.features import DEPTH
from lerobot_pad.model.dit import JointDiTSpec

SIZE_FIELDS = ("depth", "hidden_size", "num_heads", "patch_size")


@dataclass
class FeatureDefaults:
    """Features of the folder when no dataset is given (Meta-World through LeRobot's env)."""

    state_dim: int | None = None  # None: the authors' pose size, else 4
    action_dim: int = 4
    image_key: str = "observation.image"
    image_shape: tuple[int, int, int] = (3, 480, 480)


@dataclass
class Imported:
    """A foreign file read: its tensors, the config fields it decides, and how to load them."""

    state: dict
    fields: dict[str, Any]  # PadConfig fields read from the file (strings/values for draccus)
    check: Callable[[JointDiTSpec], None]  # one-line error when a config does not fit the file
    load: Callable[[Any], Report]  # JointDiT -> report
    pose_dim: int = 0
    model_name: str | None = None


def read_foreign(fmt: str, path: str | Path, patch_init: str = "replicate") -> Imported:
    obj = load_checkpoint(path)
    if fmt == "dit":
        sd = dit_format.dit_state_dict(obj)
        sizes = dit_format.read_sizes(sd)
        c = sizes.in_channels
        return Imported(sd, _size_fields(sizes, c), lambda spec: dit_format.check_dit_fits(sizes, spec),
                        lambda model: dit_format.load_dit(model, sd, patch_init))
    if fmt == "pad-authors":
        sd, args = pad_authors.authors_checkpoint(obj)
        sizes = pad_authors.read_sizes_authors(sd, args)
        fields = _size_fields(sizes.dit, sizes.latent_channels)
        fields.update(n_future_frames=sizes.n_future, pose_embedding="linear",
                      image_attends_to_other_modalities=not sizes.attn_mask)
        if sizes.frame_interval:
            fields["frame_interval"] = sizes.frame_interval
        if sizes.pose_dim:
            fields["pose_target"] = "state"  # their targets: absolute future states (action_condition)
        if sizes.text_dim == 512:
            fields["text_encoder"] = DEFAULT_CLIP  # their CLIP ViT-B/32 projected embedding
        if sizes.depth_patch:
            fields.update(extra_feature=DEPTH, extra_size=sizes.depth_size, extra_patch_size=sizes.depth_patch)
        return Imported(sd, fields, lambda spec: pad_authors.check_authors_fits(sizes, spec),
                        lambda model: pad_authors.load_pad_authors(model, sd, args), sizes.pose_dim,
                        sizes.model_name)
    raise ConversionError(f"Unknown --format {fmt!r}: choose one of {list(FORMATS)}.")


def _size_fields(sizes: dit_format.DitSizes, latent_channels: int) -> dict[str, Any]:
    fields: dict[str, Any] = dict(depth=sizes.depth, hidden_size=sizes.hidden_size, patch_size=sizes.patch_size)
    if latent_channels == 4:
        fields["image_encoder"] = "sd-vae"
    elif latent_channels == 3:
        fields["image_encoder"] = "pixels"
    else:
        raise ConversionError(f"The checkpoint's image latents have {latent_channels} channels: PAD encodes 4 (sd-vae) or 3 (pixels).")
    if sizes.latent_size:
        fields["image_size"] = sizes.latent_size * (8 if latent_channels == 4 else 1)
    return fields


def parse_overrides(policy_args: list[str]) -> dict[str, str]:
    """["--policy.num_heads=16", ...] -> {"num_heads": "16", ...}."""
    out = {}
    for arg in policy_args:
        if not arg.startswith("--policy.") or "=" not in arg:
            raise ConversionError(f"Unrecognised argument {arg!r}: config fields are given as --policy.<field>=<value>.")
        name, value = arg.removeprefix("--policy.").split("=", 1)
        out[name] = value
    return out


def build_config(imported: Imported, overrides: dict[str, str], features: FeatureDefaults | None = None,
                 dataset_meta=None) -> PadConfig:
    """PadConfig = the paper's training and sampling settings (the weights were trained that way) + the
    file's fields, unless overridden, + the overrides + the features."""
    fields = dict(PAPER_SETTINGS) | dict(imported.fields)
    if "model_size" in overrides:  # a named size decides the four sizes, except those given one by one
        for name in SIZE_FIELDS:
            fields.pop(name, None)
    else:
        match = [n for n, v in MODEL_SIZES.items()
                 if (v[0], v[1], v[3]) == (fields["depth"], fields["hidden_size"], fields["patch_size"])]
        name = match[0] if match else imported.model_name if imported.model_name in MODEL_SIZES else None
        if name is not None:
            fields["model_size"] = name
            fields.setdefault("num_heads", MODEL_SIZES[name][2])
        elif "num_heads" not in overrides:
            raise ConversionError(
                f"The checkpoint (depth {fields['depth']}, hidden {fields['hidden_size']}, patch {fields['patch_size']}) "
                "is no named model size and the weights do not say how many attention heads it has: pass "
                "--policy.num_heads=<n> (or --policy.model_size=<name>)."
            )
        if name in CPU_PRESETS or name is None:  # keep the file's encoders, not a CPU preset's
            fields.setdefault("model_size", "tiny")
    fields.setdefault("device", "cpu")
    # An imported folder is a starting point on disk: lerobot-train --policy.path=<folder> must not need a
    # Hub repo id (LeRobot's default push_to_hub=true would); --policy.push_to_hub=true --policy.repo_id=... opt in.
    fields.setdefault("push_to_hub", False)
    merged = {**{k: _arg(v) for k, v in fields.items()}, **overrides}
    try:
        config = draccus.parse(PadConfig, args=[f"--{k}={v}" for k, v in merged.items()])
    except SystemExit as e:
        raise ConversionError(f"Invalid --policy.* flags ({merged}): see the message above.") from e
    _set_features(config, imported, features or FeatureDefaults(), dataset_meta)
    return config


def _arg(value: Any) -> str:
    return "null" if value is None else str(value).lower() if isinstance(value, bool) else str(value)


def _set_features(config: PadConfig, imported: Imported, defaults: FeatureDefaults, dataset_meta) -> None:
    if dataset_meta is not None:
        from lerobot_pad.compat import dataset_to_policy_features

        features = dataset_to_policy_features(dataset_meta.features)
        config.input_features = {k: f for k, f in features.items() if f.type is not FeatureType.ACTION}
        config.output_features = {k: f for k, f in features.items() if f.type is FeatureType.ACTION}
        config.use_fps(dataset_meta.fps)
        return
    state_dim = defaults.state_dim or imported.pose_dim or 4
    config.input_features = {
        defaults.image_key: PolicyFeature(FeatureType.VISUAL, tuple(defaults.image_shape)),
        OBS_STATE: PolicyFeature(FeatureType.STATE, (state_dim,)),
    }
    if config.extra_feature:
        config.input_features[config.extra_feature] = PolicyFeature(FeatureType.VISUAL, tuple(defaults.image_shape))
    config.output_features = {ACTION: PolicyFeature(FeatureType.ACTION, (defaults.action_dim,))}


def provisional_spec(config: PadConfig) -> JointDiTSpec:
    """The JointDiT shapes a config gives, without loading the encoders (sd-vae: 4 x image_size/8)."""
    vae = config.image_encoder == "sd-vae"
    config.validate_features()
    config.require_frames()
    n, d = ((config.action_horizon, config.action_dim) if config.pose_target == "action"
            else (config.n_future_frames, config.state_dim))
    return JointDiTSpec(
        depth=config.depth, hidden_size=config.hidden_size, num_heads=config.num_heads, mlp_ratio=config.mlp_ratio,
        n_future=config.n_future_frames, latent_channels=4 if vae else 3,
        latent_size=config.image_size // 8 if vae else config.image_size, patch_size=config.patch_size,
        pose_current_dim=config.state_dim, pose_target_dim=n * d, text_dim=0,
        extra_channels=config.extra_channels, extra_size=config.extra_size, extra_patch_size=config.extra_patch_size,
        image_attends_to_other_modalities=config.image_attends_to_other_modalities,
        pose_embedding=config.pose_embedding, pose_keypoints=config.pose_keypoints, cameras=len(config.camera_keys),
    )


def import_checkpoint(
    fmt: str,
    checkpoint: str | Path,
    output: str | Path,
    policy_args: list[str] | None = None,
    patch_init: str = "replicate",
    features: FeatureDefaults | None = None,
    dataset_repo_id: str | None = None,
    dataset_root: str | Path | None = None,
    overwrite: bool = False,
) -> Report:
    """Converts `checkpoint` and writes the pretrained_model folder `output`; returns the report."""
    from lerobot_pad.modeling_pad import PadPolicy
    from lerobot_pad.processor_pad import make_pad_pre_post_processors

    output = Path(output)
    refuse_existing(output, overwrite)
    meta = None
    if dataset_root is not None or dataset_repo_id is not None:
        from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

        meta = LeRobotDatasetMetadata(dataset_repo_id or "local/dataset", root=dataset_root)
    imported = read_foreign(fmt, checkpoint, patch_init)
    config = build_config(imported, parse_overrides(policy_args or []), features, meta)
    imported.check(provisional_spec(config))  # before building a network of the wrong size
    stats = meta.stats if meta is not None else None
    policy = PadPolicy(config, dataset_stats=stats)
    report = imported.load(policy.model)
    given = any(a.startswith("--policy.num_heads=") for a in policy_args or [])
    report.notes.append(f"heads: {config.num_heads} (from {'--policy.num_heads' if given else 'model size ' + config.model_size})")
    if stats is None:
        report.notes.append("no dataset statistics: fine-tune with lerobot-train --policy.path=<output> (it takes the dataset's)")
    preprocessor, postprocessor = make_pad_pre_post_processors(config, dataset_stats=stats)

    def write(tmp: Path) -> None:
        policy.save_pretrained(tmp)
        preprocessor.save_pretrained(tmp)
        postprocessor.save_pretrained(tmp)

    write_atomically(output, write, overwrite)
    return report


def refuse_existing(output: Path, overwrite: bool) -> None:
    if output.exists() and (not output.is_dir() or any(output.iterdir())) and not overwrite:
        raise ConversionError(f"{output} exists and is not empty: choose another --output_dir or pass --overwrite.")


def write_atomically(output: Path, write: Callable[[Path], None], overwrite: bool = False) -> None:
    """write(tmp) fills a temporary folder next to `output`, which is then renamed to `output`: a run cut
    off midway leaves no half-written folder (only a `.<name>.partial-*` one, removed on errors)."""
    refuse_existing(output, overwrite)
    output.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{output.name}.partial-", dir=output.parent))
    tmp.chmod(0o755)  # mkdtemp makes it private; the folder is a normal output
    try:
        write(tmp)
        if output.exists():
            old = output.with_name(f".{output.name}.old-{tmp.name.rsplit('-', 1)[-1]}")
            output.rename(old)
            tmp.rename(output)
            shutil.rmtree(old) if old.is_dir() else old.unlink()
        else:
            tmp.rename(output)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
