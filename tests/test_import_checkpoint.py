"""lerobot-pad-import-checkpoint: DiT and PAD-authors files -> PAD, checked against reference forwards
written here from DiT's and the authors' equations (their key names and shapes, not PAD's modules)."""

from __future__ import annotations

import argparse
import math
import subprocess
import sys
from types import SimpleNamespace

import numpy as np
import pytest
import torch
import torch.nn.functional as F  # noqa: N812
from conftest import observation, train_batch

from lerobot_pad import PadPolicy
from lerobot_pad.convert.common import ConversionError, load_checkpoint
from lerobot_pad.convert.dit import dit_state_dict, load_dit
from lerobot_pad.convert.importer import FeatureDefaults, import_checkpoint, write_atomically
from lerobot_pad.convert.pad_authors import authors_checkpoint, load_pad_authors
from lerobot_pad.model.dit import EXTRA, IMAGE, POSE, JointDiT, JointDiTSpec, Modality, TimestepEmbedder, sincos_2d

MINILM_DIM = 384  # the CPU presets' offline text encoder


# --- DiT's equations, written independently ---------------------------------------------------------
def np_sincos_1d(dim: int, pos: np.ndarray) -> np.ndarray:
    omega = 1.0 / 10000 ** (np.arange(dim // 2, dtype=np.float64) / (dim / 2.0))
    out = np.einsum("m,d->md", pos.reshape(-1).astype(np.float64), omega)
    return np.concatenate([np.sin(out), np.cos(out)], axis=1)


def np_sincos_2d(dim: int, grid: int) -> np.ndarray:
    """DiT's get_2d_sincos_pos_embed: meshgrid(w, h), so the first half encodes the column."""
    g = np.stack(np.meshgrid(np.arange(grid, dtype=np.float32), np.arange(grid, dtype=np.float32)), axis=0)
    return np.concatenate([np_sincos_1d(dim // 2, g[0]), np_sincos_1d(dim // 2, g[1])], axis=1)


def ref_timestep(t: torch.Tensor, dim: int = 256) -> torch.Tensor:
    half = dim // 2
    freqs = torch.exp(-math.log(10000) * torch.arange(half, dtype=torch.float32) / half)
    args = t.float()[:, None] * freqs[None]
    return torch.cat([torch.cos(args), torch.sin(args)], dim=-1)


def lin(sd, name, x):
    return x @ sd[f"{name}.weight"].T + sd[f"{name}.bias"]


def ln(x):
    return F.layer_norm(x, x.shape[-1:], eps=1e-6)


def ref_block(sd, i, x, c, heads, allowed):
    b, n, d = x.shape
    sh1, sc1, g1, sh2, sc2, g2 = lin(sd, f"blocks.{i}.adaLN_modulation.1", F.silu(c)).chunk(6, dim=-1)
    h = ln(x) * (1 + sc1[:, None]) + sh1[:, None]
    q, k, v = lin(sd, f"blocks.{i}.attn.qkv", h).reshape(b, n, 3, heads, d // heads).permute(2, 0, 3, 1, 4)
    logits = q @ k.transpose(-1, -2) / math.sqrt(d // heads)
    if allowed is not None:
        logits = logits.masked_fill(~allowed, float("-inf"))
    att = (logits.softmax(-1) @ v).transpose(1, 2).reshape(b, n, d)
    x = x + g1[:, None] * lin(sd, f"blocks.{i}.attn.proj", att)
    h = ln(x) * (1 + sc2[:, None]) + sh2[:, None]
    mlp = lin(sd, f"blocks.{i}.mlp.fc2", F.gelu(lin(sd, f"blocks.{i}.mlp.fc1", h), approximate="tanh"))
    return x + g2[:, None] * mlp


def ref_patchify(sd, name, x, p):
    return F.conv2d(x, sd[f"{name}.weight"], sd[f"{name}.bias"], stride=p).flatten(2).transpose(1, 2)


def ref_final(sd, ada, linear, x, c):
    shift, scale = lin(sd, ada, F.silu(c)).chunk(2, dim=-1)
    return lin(sd, linear, ln(x) * (1 + scale[:, None]) + shift[:, None])


def ref_unpatchify(x, c, p):
    n, t, _ = x.shape
    h = int(t**0.5)
    return torch.einsum("nhwpqc->nchpwq", x.reshape(n, h, h, p, p, c)).reshape(n, c, h * p, h * p)


# --- random files in DiT's and the authors' exact key names and shapes -------------------------------
def _randn(g, *shape):
    return torch.randn(*shape, generator=g) * 0.2


def dit_file(depth=2, d=32, c=4, p=2, grid=4, classes=10, seed=0) -> dict[str, torch.Tensor]:
    """DiT(input_size=grid*p, patch_size=p, in_channels=c, hidden_size=d, depth, learn_sigma=True)."""
    g = torch.Generator().manual_seed(seed)
    sd = {
        "pos_embed": torch.from_numpy(np_sincos_2d(d, grid)).float()[None],
        "x_embedder.proj.weight": _randn(g, d, c, p, p), "x_embedder.proj.bias": _randn(g, d),
        "t_embedder.mlp.0.weight": _randn(g, d, 256), "t_embedder.mlp.0.bias": _randn(g, d),
        "t_embedder.mlp.2.weight": _randn(g, d, d), "t_embedder.mlp.2.bias": _randn(g, d),
        "y_embedder.embedding_table.weight": _randn(g, classes + 1, d),
        "final_layer.linear.weight": _randn(g, p * p * 2 * c, d), "final_layer.linear.bias": _randn(g, p * p * 2 * c),
        "final_layer.adaLN_modulation.1.weight": _randn(g, 2 * d, d),
        "final_layer.adaLN_modulation.1.bias": _randn(g, 2 * d),
    }
    for i in range(depth):
        for name, shape in {"attn.qkv": (3 * d, d), "attn.proj": (d, d), "mlp.fc1": (4 * d, d),
                            "mlp.fc2": (d, 4 * d), "adaLN_modulation.1": (6 * d, d)}.items():
            sd[f"blocks.{i}.{name}.weight"] = _randn(g, *shape)
            sd[f"blocks.{i}.{name}.bias"] = _randn(g, shape[0])
    return sd


AUTHORS = dict(depth=2, d=32, c=4, p=2, grid=4, k=2, s=4, text=512, d_size=8, d_patch=4)


def authors_file(depth=2, d=32, c=4, p=2, grid=4, k=2, s=4, text=512, d_size=8, d_patch=4, depth_tokens=True,
                 learnable_pos=False, seed=1) -> tuple[dict, argparse.Namespace]:
    """The authors' DiT with --dynamics --text_cond --action_condition --action_steps k --attn_mask
    [--use_depth]: (state dict, args)."""
    g = torch.Generator().manual_seed(seed)
    sd = dit_file(depth, d, c, p, grid, seed=seed)
    del sd["y_embedder.embedding_table.weight"]
    sd["x_embedder.proj.weight"] = _randn(g, d, c * (k + 1), p, p)
    sd["y_embedder.embedding_table.weight"], sd["y_embedder.embedding_table.bias"] = _randn(g, d, text), _randn(g, d)
    sd["final_layer.linear.weight"] = _randn(g, p * p * c * 2 * k, d)
    sd["final_layer.linear.bias"] = _randn(g, p * p * c * 2 * k)
    sd["a_embedder.weight"], sd["a_embedder.bias"] = _randn(g, d, s * (k + 1)), _randn(g, d)
    pos0 = torch.from_numpy(np_sincos_1d(d, np.arange(1, dtype=np.float32))).float()[None]
    sd["a_pos_embed"] = _randn(g, 1, 1, d) if learnable_pos else pos0
    sd["final_layer.a_linear.weight"], sd["final_layer.a_linear.bias"] = _randn(g, 2 * k * s, d), _randn(g, 2 * k * s)
    sd["final_layer.a_adaLN_modulation.1.weight"] = _randn(g, 2 * d, d)
    sd["final_layer.a_adaLN_modulation.1.bias"] = _randn(g, 2 * d)
    args = argparse.Namespace(predict_horizon=k, dynamics=True, text_cond=True, attn_mask=True, action_steps=k,
                              action_dim=s, action_condition=True, absolute_action=True, action_scale=1.0,
                              learnable_action_pos=learnable_pos, use_depth=depth_tokens, skip_step=4,
                              d_hidden_size=d_size, d_patch_size=d_patch)
    if depth_tokens:
        ratio = d_patch // p
        table = np_sincos_2d(d, grid).reshape(grid, grid, d)[::ratio, ::ratio].reshape(-1, d)
        sd["d_pos_embed"] = torch.from_numpy(table).float()[None]
        sd["d_embedder.proj.weight"], sd["d_embedder.proj.bias"] = _randn(g, d, k + 1, d_patch, d_patch), _randn(g, d)
        sd["final_layer.d_linear.weight"] = _randn(g, d_patch**2 * 2 * k, d)
        sd["final_layer.d_linear.bias"] = _randn(g, d_patch**2 * 2 * k)
        sd["final_layer.d_adaLN_modulation.1.weight"] = _randn(g, 2 * d, d)
        sd["final_layer.d_adaLN_modulation.1.bias"] = _randn(g, 2 * d)
    return sd, args


def ref_authors(sd, args, heads, x, x_cond, t, y, a, a_cond, dn, d_cond):
    """Their DiT.forward: returns the epsilon halves (image (B,kC,H,W), pose (B,n*S), depth (B,k,h,w))."""
    p = sd["x_embedder.proj.weight"].shape[-1]
    tokens = [ref_patchify(sd, "x_embedder.proj", torch.cat([x, x_cond], 1), p) + sd["pos_embed"]]
    tokens.append((lin(sd, "a_embedder", torch.cat([a, a_cond], -1)) + sd["a_pos_embed"][:, 0])[:, None])
    if args.use_depth:
        tokens.append(ref_patchify(sd, "d_embedder.proj", torch.cat([dn, d_cond], 1), args.d_patch_size) + sd["d_pos_embed"])
    h = torch.cat(tokens, 1)
    n_img = tokens[0].shape[1]
    allowed = torch.ones(h.shape[1], h.shape[1], dtype=torch.bool)
    if args.attn_mask:
        allowed[:n_img, n_img:] = False  # their static mask: images do not see pose/depth tokens
    c = lin(sd, "t_embedder.mlp.2", F.silu(lin(sd, "t_embedder.mlp.0", ref_timestep(t)))) + lin(sd, "y_embedder.embedding_table", y)
    for i in range(sum(1 for key in sd if key.endswith("attn.qkv.weight"))):
        h = ref_block(sd, i, h, c, heads, allowed)
    kc = x.shape[1]
    img = ref_unpatchify(ref_final(sd, "final_layer.adaLN_modulation.1", "final_layer.linear", h[:, :n_img], c), 2 * kc, p)
    pose = ref_final(sd, "final_layer.a_adaLN_modulation.1", "final_layer.a_linear", h[:, n_img:n_img + 1], c)[:, 0]
    out = [img[:, :kc], pose[:, : a.shape[-1]]]
    if args.use_depth:
        k = dn.shape[1]
        dep = ref_final(sd, "final_layer.d_adaLN_modulation.1", "final_layer.d_linear", h[:, n_img + 1:], c)
        out.append(ref_unpatchify(dep, 2 * k, args.d_patch_size)[:, :k])
    return out


def ref_dit_without_label(sd, heads, x, t):
    """DiT.forward with the label embedding left out (c = t_embedder(t)): epsilon (B, C, H, W)."""
    p = sd["x_embedder.proj.weight"].shape[-1]
    h = ref_patchify(sd, "x_embedder.proj", x, p) + sd["pos_embed"]
    c = lin(sd, "t_embedder.mlp.2", F.silu(lin(sd, "t_embedder.mlp.0", ref_timestep(t))))
    for i in range(sum(1 for key in sd if key.endswith("attn.qkv.weight"))):
        h = ref_block(sd, i, h, c, heads, None)
    out_c = sd["final_layer.linear.weight"].shape[0] // (p * p)
    return ref_unpatchify(ref_final(sd, "final_layer.adaLN_modulation.1", "final_layer.linear", h, c), out_c, p)[:, : x.shape[1]]


# --- fixed tables ------------------------------------------------------------------------------------
@pytest.mark.parametrize("dim,grid", [(32, 4), (1152, 16), (64, 5)])
def test_sincos_table_is_dits_layout(dim, grid):
    np.testing.assert_allclose(sincos_2d(dim, grid).numpy(), np_sincos_2d(dim, grid), atol=1e-6)


def test_timestep_frequencies_are_dits():
    emb = TimestepEmbedder(8)
    emb.mlp = torch.nn.Identity()
    t = torch.tensor([0, 1, 17, 999])
    torch.testing.assert_close(emb(t), ref_timestep(t))


# --- PAD-authors files ---------------------------------------------------------------------------------
def _authors_spec(depth_tokens=True, **kw) -> JointDiTSpec:
    a = {**AUTHORS, **kw}
    return JointDiTSpec(depth=a["depth"], hidden_size=a["d"], num_heads=2, mlp_ratio=4.0, n_future=a["k"],
                        latent_channels=a["c"], latent_size=a["grid"] * a["p"], patch_size=a["p"],
                        pose_current_dim=a["s"], pose_target_dim=a["k"] * a["s"], text_dim=a["text"],
                        extra_channels=1 if depth_tokens else 0, extra_size=a["d_size"], extra_patch_size=a["d_patch"],
                        pose_embedding="linear")


def _inputs(b=3, seed=5, **kw):
    a = {**AUTHORS, **kw}
    g = torch.Generator().manual_seed(seed)
    size = a["grid"] * a["p"]
    return dict(
        x=torch.randn(b, a["k"] * a["c"], size, size, generator=g), x_cond=torch.randn(b, a["c"], size, size, generator=g),
        t=torch.tensor([3, 500, 999][:b]), y=torch.randn(b, a["text"], generator=g),
        a=torch.randn(b, a["k"] * a["s"], generator=g), a_cond=torch.randn(b, a["s"], generator=g),
        dn=torch.randn(b, a["k"], a["d_size"], a["d_size"], generator=g),
        d_cond=torch.randn(b, 1, a["d_size"], a["d_size"], generator=g),
    )


def _pad_forward(model, i, pose_present):
    b = i["x"].shape[0]
    ones = torch.ones(b)
    bundle = {IMAGE: Modality(i["x"], i["x_cond"], ones), POSE: Modality(i["a"], i["a_cond"], pose_present)}
    if model.spec.extra_channels:
        bundle[EXTRA] = Modality(i["dn"], i["d_cond"], ones)
    return model(bundle, i["t"], i["y"])


@pytest.mark.parametrize("learnable_pos", [False, True])
def test_authors_checkpoint_gives_their_epsilon(tmp_path, learnable_pos):
    sd, args = authors_file(learnable_pos=learnable_pos)
    path = tmp_path / "pad.pt"
    torch.save({"model": sd, "args": args}, path)
    sd_read, args_read = authors_checkpoint(load_checkpoint(path))
    model = JointDiT(_authors_spec()).eval()
    report = load_pad_authors(model, sd_read, args_read)
    assert report.count("initialised") == 0 and report.count("dropped") == 0
    assert "learned variance dropped" in report.table()

    i = _inputs()
    pose_present = torch.tensor([1.0, 1.0, 0.0])  # the last sample is video-only: their code feeds zero poses
    i["a"][2], i["a_cond"][2] = 0, 0
    with torch.no_grad():
        img, pose, dep = ref_authors(sd, args, 2, **i)
        out = _pad_forward(model, i, pose_present)
    torch.testing.assert_close(out[IMAGE], img, atol=1e-5, rtol=1e-4)  # every sample: images never see pose
    torch.testing.assert_close(out[POSE][:2], pose[:2], atol=1e-5, rtol=1e-4)
    # Depth of the video-only sample differs by design: PAD masks its padded pose token, theirs attends to it.
    torch.testing.assert_close(out[EXTRA][:2], dep[:2], atol=1e-5, rtol=1e-4)


def test_authors_checkpoint_without_depth_or_attention_mask():
    sd, args = authors_file(depth_tokens=False)
    args.attn_mask = False  # everybody attends everybody: PAD's image_attends_to_other_modalities
    spec = JointDiTSpec(**{**_authors_spec(depth_tokens=False).__dict__, "image_attends_to_other_modalities": True})
    model = JointDiT(spec).eval()
    load_pad_authors(model, sd, vars(args))
    i = _inputs()
    with torch.no_grad():
        img, pose = ref_authors(sd, args, 2, **i)
        out = _pad_forward(model, i, torch.ones(3))
    torch.testing.assert_close(out[IMAGE], img, atol=1e-5, rtol=1e-4)
    torch.testing.assert_close(out[POSE], pose, atol=1e-5, rtol=1e-4)


# --- DiT files -----------------------------------------------------------------------------------------
def _dit_spec(k=2) -> JointDiTSpec:
    return JointDiTSpec(depth=2, hidden_size=32, num_heads=2, mlp_ratio=4.0, n_future=k, latent_channels=4,
                        latent_size=8, patch_size=2, pose_current_dim=4, pose_target_dim=8, text_dim=16)


@pytest.mark.parametrize("layout", ["bare", "train.py"])
@pytest.mark.parametrize("patch_init", ["replicate", "noisy_only"])
def test_dit_init_reproduces_dits_epsilon_for_every_future_frame(tmp_path, layout, patch_init):
    """What carries over exactly: with the text and pose layers at zero (the paper's init), the image path
    (patch embedding, positions, t-embedding, blocks, head) is DiT's with the label embedding left out.
    replicate: k+1 copies of one latent give DiT's tokens; noisy_only: the latent in the first noisy slot."""
    sd = dit_file()
    path = tmp_path / "dit.pt"
    ema = {k: v + 1 for k, v in sd.items()}  # train.py checkpoints: the EMA weights are the ones taken
    obj = sd if layout == "bare" else {"model": ema, "ema": sd, "opt": {"state": {}}, "args": argparse.Namespace(model="DiT-S/2")}
    torch.save(obj, path)
    state = dit_state_dict(load_checkpoint(path))
    k = 2
    model = JointDiT(_dit_spec(k)).eval()
    report = load_dit(model, state, patch_init)
    assert "y_embedder.embedding_table.weight" in report.table() and report.count("checked") == 1

    g = torch.Generator().manual_seed(3)
    x = torch.randn(2, 4, 8, 8, generator=g)
    t = torch.tensor([10, 700])
    if patch_init == "replicate":
        noisy, current = torch.cat([x] * k, 1), x
    else:
        noisy, current = torch.cat([x, torch.zeros_like(x)], 1), torch.randn(2, 4, 8, 8, generator=g)
    bundle = {IMAGE: Modality(noisy, current, torch.ones(2)),
              POSE: Modality(torch.randn(2, 8, generator=g), torch.randn(2, 4, generator=g), torch.ones(2))}
    with torch.no_grad():
        out = model(bundle, t, torch.randn(2, 16, generator=g))  # any text: its projection starts at zero
        eps = ref_dit_without_label(sd, 2, x, t)
    for f in range(k):
        torch.testing.assert_close(out[IMAGE][:, 4 * f : 4 * (f + 1)], eps, atol=1e-5, rtol=1e-4)
    assert torch.all(out[POSE] == 0)  # the pose head starts at zero


# --- errors ----------------------------------------------------------------------------------------------
class NotAllowed:
    """A custom class in a checkpoint: the loader must refuse it, not run its unpickling."""


def test_safe_loader_refuses_other_pickled_objects(tmp_path):
    path = tmp_path / "evil.pt"
    torch.save({"model": {}, "args": NotAllowed()}, path)
    with pytest.raises(ConversionError, match="NotAllowed.*allow-list") as e:
        load_checkpoint(path)
    assert "\n" not in str(e.value)


def _tiny_dit_file(tmp_path, **kw):
    """A DiT over 3-channel latents (PAD's weight-free `pixels` encoder): policies load offline."""
    path = tmp_path / "dit_tiny.pt"
    torch.save(dit_file(c=3, **kw), path)
    return path


@pytest.mark.parametrize("flags,have,need", [
    (["--policy.hidden_size=64"], "(32, 3, 2, 2)", "(64, 3, 2, 2)"),  # B-sized weights, XL-like config
    (["--policy.patch_size=4"], "(32, 3, 2, 2)", "(32, 3, 4, 4)"),
    (["--policy.model_size=XL/2"], "(2)", "(28)"),
])
def test_a_file_that_does_not_fit_the_config_is_a_one_line_error(tmp_path, flags, have, need):
    path = _tiny_dit_file(tmp_path)
    with pytest.raises(ConversionError) as e:
        import_checkpoint("dit", path, tmp_path / "out", ["--policy.num_heads=2", *flags])
    message = str(e.value)
    assert "\n" not in message and have in message and need in message, message
    assert not (tmp_path / "out").exists()


def test_output_is_written_atomically_and_not_overwritten(tmp_path):
    out = tmp_path / "out"

    def broken(tmp):
        (tmp / "config.json").write_text("{}")
        raise KeyboardInterrupt  # cut off midway

    with pytest.raises(KeyboardInterrupt):
        write_atomically(out, broken)
    assert list(tmp_path.iterdir()) == []  # neither the output nor a partial folder
    write_atomically(out, lambda tmp: (tmp / "a").write_text("1"))
    with pytest.raises(ConversionError, match="--overwrite"):
        write_atomically(out, lambda tmp: (tmp / "b").write_text("2"))
    write_atomically(out, lambda tmp: (tmp / "b").write_text("2"), overwrite=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"] and sorted(p.name for p in out.iterdir()) == ["b"]


# --- the folder: from_pretrained, predict, fine-tuning, the CLI ---------------------------------------------
def _meta(state_dim=4, action_dim=4):
    def stats(dim):
        return {"min": -torch.ones(dim), "max": torch.ones(dim), "mean": torch.zeros(dim), "std": torch.ones(dim)}

    features = {
        "observation.image": {"dtype": "image", "shape": (24, 24, 3), "names": ["height", "width", "channels"]},
        "observation.state": {"dtype": "float32", "shape": (state_dim,), "names": None},
        "action": {"dtype": "float32", "shape": (action_dim,), "names": None},
    }
    return SimpleNamespace(repo_id="robot/new", total_frames=50, features=features, fps=10,
                           stats={"observation.state": stats(state_dim), "action": stats(action_dim)})


def test_imported_dit_folder_loads_predicts_and_fine_tunes(tmp_path):
    out = tmp_path / "pad_from_dit"
    report = import_checkpoint("dit", _tiny_dit_file(tmp_path), out,
                               ["--policy.num_heads=2", "--policy.n_future_frames=2", "--policy.num_inference_steps=2"],
                               features=FeatureDefaults(image_shape=(3, 24, 24)))
    assert report.count("adapted") == 3
    policy = PadPolicy.from_pretrained(out).eval()
    assert policy.config.pose_embedding == "mlp" and policy.spec.latent_size == 8
    prediction = policy.predict(observation(policy.config))
    assert prediction.image_latents.shape == (2, 2, 3, 8, 8) and torch.isfinite(prediction.poses).all()

    # Fine-tuning as lerobot-train --policy.path does: the dataset's features and statistics, what fits loaded.
    meta = _meta(state_dim=4, action_dim=3)  # another action size: new pose layers
    tuned = PadPolicy.from_pretrained(out, dataset_stats=meta.stats, dataset_meta=meta)
    for key in ("blocks.1.mlp.0.weight", "image_embed.proj.weight", "image_head.linear.weight"):
        torch.testing.assert_close(tuned.model.state_dict()[key], policy.model.state_dict()[key])
    loss, _ = tuned.train()(train_batch(tuned.config, batch_size=2))
    assert torch.isfinite(loss)


def _tiny_authors_file(tmp_path):
    sd, args = authors_file(c=3, text=MINILM_DIM)
    path = tmp_path / "pad_authors.pt"
    torch.save({"model": sd, "args": args}, path)
    return path


def test_imported_authors_folder_loads_and_predicts(tmp_path):
    out = tmp_path / "pad_from_authors"
    import_checkpoint("pad-authors", _tiny_authors_file(tmp_path), out,
                      ["--policy.num_heads=2", "--policy.num_inference_steps=2"],
                      features=FeatureDefaults(image_shape=(3, 24, 24)))
    policy = PadPolicy.from_pretrained(out).eval()
    c = policy.config
    assert (c.pose_embedding, c.pose_target, c.n_future_frames, c.extra_patch_size) == ("linear", "state", 2, 4)
    assert not c.image_attends_to_other_modalities and c.state_dim == 4
    prediction = policy.predict(observation(c))
    assert prediction.poses.shape == (2, 2, 4) and prediction.extra_latents.shape == (2, 2, 1, 8, 8)


def test_cli_end_to_end(tmp_path):
    out = tmp_path / "folder"
    cmd = [sys.executable, "-m", "lerobot_pad.cli.import_checkpoint", "--format", "pad-authors",
           "--checkpoint", str(_tiny_authors_file(tmp_path)), "--output_dir", str(out), "--policy.num_heads=2"]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert "PAD tensor" in done.stdout and "learned variance dropped" in done.stdout
    assert {"config.json", "model.safetensors", "policy_preprocessor.json"} <= {p.name for p in out.iterdir()}
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=300)  # refuses to overwrite
    assert again.returncode == 2 and "--overwrite" in again.stderr and "--output_dir" in again.stderr


def test_pose_embedding_is_a_checked_choice():
    from conftest import tiny_config

    with pytest.raises(ValueError, match="pose_embedding"):
        tiny_config(pose_embedding="conv")
    policy = PadPolicy(tiny_config(pose_embedding="linear"))
    assert torch.all(policy.model.pose_embed.weight == 0)  # zero-initialised robot layer, as the paper
    torch.testing.assert_close(policy.model.pose_embed.pos, torch.cat([torch.zeros(16), torch.ones(16)]))
