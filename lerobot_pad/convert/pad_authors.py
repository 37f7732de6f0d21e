"""The PAD authors' checkpoints (Robert-gyj/Prediction_with_Action, e.g. bridge-pre) -> PAD's JointDiT.

Input: {"model": state_dict, "args": argparse.Namespace} as their train scripts save it (read with the
allow-listed loader of convert.common). Their network is DiT with `dynamics` (the future latents
stacked with the current one), `text_cond` (a Linear over the CLIP ViT-B/32 projected text embedding,
512-d) and optionally a pose token (`action_steps > 0` with `action_condition`) and depth tokens
(`use_depth`). Every size is read from the tensors; args fill in what the tensors cannot say (heads
from args.model, the attention mask, the frame interval).

    x_embedder.proj (D, (k+1)*C, p, p)   -> image_embed.proj            as it is: their channel order is
                                            PAD's (k noisy futures frame-major, the clean current last)
    pos_embed, d_pos_embed               -> checked against PAD's fixed tables (DiT layout; the depth
                                            table subsamples the image one at the depth patches' corners)
    blocks.*, t_embedder.*               -> as in convert.dit (mlp.fc1/fc2 -> mlp.0/2)
    y_embedder.embedding_table (D, 512)  -> text_proj                    as it is
    a_embedder (D, n*S + S)              -> pose_embed (pose_embedding="linear": one Linear over
                                            [noisy future poses, current pose], then their fixed 1-D
                                            sin-cos of position 0, which PAD recomputes); a learned
                                            a_pos_embed (learnable_action_pos) is folded into the bias
    final_layer.linear (p*p*2kC, D)      -> image_head.linear (p*p*kC, D): epsilon channels kept (the
                                            first kC of every patch, their unpatchify 'nhwpqc' then
                                            split(C)), the learned variance dropped
    final_layer.a_linear (2nS, D)        -> pose_head.linear (nS, D): epsilon kept, variance dropped
    final_layer.a_adaLN_modulation.1     -> pose_head.adaLN_modulation.1
    d_embedder.proj, final_layer.d_*     -> extra_embed / extra_head (depth, 1 channel), epsilon kept
    args.attn_mask (not in the weights)  -> image_attends_to_other_modalities = not attn_mask

PAD samples with DDIM on epsilon; the variance halves only served their hybrid (learned-sigma) loss.
Their poses were `state * args.action_scale` in robot units; PAD feeds normalised poses (LeRobot's
MIN_MAX): fine-tune before trusting the pose head on a new robot.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from torch import Tensor

from lerobot_pad.convert.common import ConversionError, Report, TensorMap, check_fits, namespace_dict
from lerobot_pad.convert.dit import DitSizes, backbone_pairs, copy_backbone, eps_rows, read_sizes
from lerobot_pad.model.dit import JointDiT, JointDiTSpec


def authors_checkpoint(obj: object) -> tuple[dict[str, Tensor], dict[str, Any]]:
    """(state dict, args as a dict) of an authors' file."""
    if not isinstance(obj, dict) or not isinstance(obj.get("model"), dict):
        found = sorted(obj)[:5] if isinstance(obj, dict) else type(obj).__name__
        raise ConversionError(f"Not a PAD-authors checkpoint: expected {{'model': state_dict, 'args': ...}}, found {found}.")
    sd = {k.removeprefix("module."): v for k, v in obj["model"].items() if isinstance(v, Tensor)}
    if "x_embedder.proj.weight" not in sd:
        raise ConversionError("Not a PAD-authors checkpoint: its 'model' has no x_embedder.proj.weight.")
    return sd, namespace_dict(obj.get("args"))


@dataclass(frozen=True)
class AuthorsSizes:
    """What an authors' file says about the network (tensors first, args for the rest)."""

    dit: DitSizes
    n_future: int  # k
    latent_channels: int  # C
    pose_dim: int  # S (their action_dim), 0 without a pose token
    pose_steps: int  # n (their action_steps)
    text_dim: int  # 0: a class-label table instead of text
    depth_patch: int  # 0 without depth
    depth_size: int
    attn_mask: bool
    model_name: str | None  # e.g. "XL/2" from args.model
    frame_interval: int | None
    notes: tuple[str, ...] = ()


def read_sizes_authors(sd: dict[str, Tensor], args: dict[str, Any]) -> AuthorsSizes:
    dit = read_sizes(sd)
    in_ch = dit.in_channels
    noisy = dit.head_channels // 2  # k*C: the head outputs eps and variance for every noisy channel
    if dit.head_channels % 2 or not 0 < noisy < in_ch:
        raise ConversionError(
            f"final_layer.linear gives {dit.head_channels} channels per patch for {in_ch} input channels: not the "
            "authors' dynamics model (2*k*C outputs for (k+1)*C inputs)."
        )
    c = in_ch - noisy
    k = noisy // c
    if "predict_horizon" in args and int(args["predict_horizon"]) != k:
        raise ConversionError(f"args.predict_horizon={args['predict_horizon']} but the tensors say k={k} future frames.")
    notes = []
    pose_dim = pose_steps = 0
    if "a_embedder.weight" in sd:
        a_pos = sd.get("a_pos_embed")
        if a_pos is not None and a_pos.shape[1] != 1:
            raise ConversionError(
                f"a_pos_embed has {a_pos.shape[1]} pose tokens (action_condition=False, one token per step): "
                "PAD has one pose token over [future poses, current pose]; only action_condition files convert."
            )
        inp, out = sd["a_embedder.weight"].shape[1], sd["final_layer.a_linear.weight"].shape[0]
        pose_dim = inp - out // 2  # in = S*(n+1), out = 2*S*n
        pose_steps = (out // 2) // pose_dim if pose_dim > 0 else 0
        if pose_dim <= 0 or pose_dim * (pose_steps + 1) != inp:
            raise ConversionError(f"a_embedder takes {inp} values and a_linear gives {out}: not [n*S noisy + S current] -> 2*n*S.")
    text = sd.get("y_embedder.embedding_table.weight")
    text_dim = text.shape[1] if text is not None and "y_embedder.embedding_table.bias" in sd else 0
    depth_patch = depth_size = 0
    if "d_embedder.proj.weight" in sd:
        depth_patch = sd["d_embedder.proj.weight"].shape[-1]
        n_depth = sd["d_pos_embed"].shape[1] if "d_pos_embed" in sd else None
        depth_size = int(round(n_depth**0.5)) * depth_patch if n_depth else int(args.get("d_hidden_size", 32))
    if "attn_mask" in args:
        attn_mask = bool(args["attn_mask"])
    else:
        attn_mask = True
        notes.append("args has no attn_mask: assumed on (image tokens do not attend to pose/depth), as their scripts run")
    name = args.get("model")
    model_name = name.removeprefix("DiT-") if isinstance(name, str) else None
    interval = args.get("skip_step")
    if pose_steps and args.get("action_scale", 1) != 1:
        notes.append(f"their poses were state * action_scale={args['action_scale']}; PAD feeds normalised poses: fine-tune")
    return AuthorsSizes(dit, k, c, pose_dim, pose_steps, text_dim, depth_patch, depth_size, attn_mask,
                        model_name, int(interval) if interval else None, tuple(notes))


def check_authors_fits(sizes: AuthorsSizes, spec: JointDiTSpec) -> None:
    k, c = spec.n_future, spec.latent_channels
    why = f"hidden_size {spec.hidden_size}, patch_size {spec.patch_size}, (k+1)*C = ({k}+1)*{c}"
    pairs = backbone_pairs(sizes.dit, spec, (k + 1) * c, why)
    if sizes.pose_dim:
        pairs.append(("a_embedder.weight", (sizes.dit.hidden_size, sizes.pose_dim * (sizes.pose_steps + 1)),
                      (spec.hidden_size, spec.pose_target_dim + spec.pose_current_dim),
                      f"pose token over {spec.pose_target_dim} future + {spec.pose_current_dim} current values"))
    check_fits(pairs)
    if sizes.depth_patch and not spec.extra_channels:
        raise ConversionError("The checkpoint has depth tokens (d_embedder) but the config no extra modality: set --policy.extra_feature.")


def load_pad_authors(model: JointDiT, sd: dict[str, Tensor], args: dict[str, Any]) -> Report:
    """Fills `model` from an authors' state dict and args (see the module docstring); returns the report."""
    s = model.spec
    sizes = read_sizes_authors(sd, args)
    check_authors_fits(sizes, s)
    report = Report(notes=list(sizes.notes))
    tm = TensorMap(model, sd, report)
    k, c, p = s.n_future, s.latent_channels, s.patch_size

    for leaf in ("weight", "bias"):
        tm.copy(f"image_embed.proj.{leaf}", f"x_embedder.proj.{leaf}")
    tm.check("pos_embed", model.image_embed.pos[0], "2-D sin-cos table")
    copy_backbone(tm, s.depth)
    if sizes.text_dim:
        hint = f"the file's text Linear takes {sizes.text_dim}-d embeddings (CLIP ViT-B/32: --policy.text_encoder=openai/clip-vit-base-patch32)"
        for leaf in ("weight", "bias"):
            tm.copy(f"text_proj.{leaf}", f"y_embedder.embedding_table.{leaf}", hint=hint)
    else:
        tm.drop("y_embedder.embedding_table.weight", "class-label table (text_cond off): text_proj starts at zero")

    # Image head: epsilon half of every patch's 2kC channels.
    how = f"epsilon kept (first {k * c} of {2 * k * c} channels per patch), learned variance dropped"
    for leaf in ("weight", "bias"):
        tm.put(f"image_head.linear.{leaf}", eps_rows(tm.get(f"final_layer.linear.{leaf}"), p, 2 * k * c, k * c),
               f"final_layer.linear.{leaf}", how)
        tm.copy(f"image_head.adaLN_modulation.1.{leaf}", f"final_layer.adaLN_modulation.1.{leaf}")

    if sizes.pose_dim:
        _load_pose(tm, model, sizes)
    if sizes.depth_patch:
        _load_depth(tm, model, sizes)
    tm.apply()
    return report


def _load_pose(tm: TensorMap, model: JointDiT, sizes: AuthorsSizes) -> None:
    if model.spec.pose_embedding != "linear":
        raise ConversionError("The checkpoint's pose token is one Linear: convert with --policy.pose_embedding=linear.")
    tm.copy("pose_embed.weight", "a_embedder.weight")
    bias, how = tm.get("a_embedder.bias"), ""
    if "a_pos_embed" in tm.source:
        offset = tm.get("a_pos_embed").reshape(-1) - model.pose_embed.pos
        if offset.abs().max() > 1e-6:
            bias, how = bias + offset, "a_pos_embed minus PAD's fixed position-0 table folded into the bias"
        else:
            tm.report.add("-", "a_pos_embed", "checked", "equals PAD's fixed 1-D sin-cos of position 0")
    tm.put("pose_embed.bias", bias, "a_embedder.bias", how)
    n = model.spec.pose_target_dim
    how = f"epsilon kept (first {n} of {2 * n} outputs), learned variance dropped"
    for leaf in ("weight", "bias"):
        tm.put(f"pose_head.linear.{leaf}", tm.get(f"final_layer.a_linear.{leaf}")[:n], f"final_layer.a_linear.{leaf}", how)
        tm.copy(f"pose_head.adaLN_modulation.1.{leaf}", f"final_layer.a_adaLN_modulation.1.{leaf}")


def _load_depth(tm: TensorMap, model: JointDiT, sizes: AuthorsSizes) -> None:
    s = model.spec
    k, pd = s.n_future, s.extra_patch_size
    for leaf in ("weight", "bias"):
        tm.copy(f"extra_embed.proj.{leaf}", f"d_embedder.proj.{leaf}",
                hint=f"depth: {k}+1 one-channel frames, patch {sizes.depth_patch}")
    tm.check("d_pos_embed", model.extra_embed.pos[0], "depth position table")
    how = f"epsilon kept (first {k} of {2 * k} channels per patch), learned variance dropped"
    for leaf in ("weight", "bias"):
        tm.put(f"extra_head.linear.{leaf}", eps_rows(tm.get(f"final_layer.d_linear.{leaf}"), pd, 2 * k, k),
               f"final_layer.d_linear.{leaf}", how)
        tm.copy(f"extra_head.adaLN_modulation.1.{leaf}", f"final_layer.d_adaLN_modulation.1.{leaf}")
