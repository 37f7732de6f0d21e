#!/usr/bin/env python
"""What the latent cache saves: PAD training with the frozen SD-VAE's latents read from the cache vs
encoded every step, in one run on this machine, and the same for the paper's setup from FLOPs.

  1. measured: training throughput (forward + backward + grad clip + AdamW step) of a PAD preset on
     batches of a generated LeRobotDataset, with a small random AutoencoderKL (4 down blocks, x8) as the
     image encoder, cache off vs on; the one-off cost of building the cache and after how many steps it
     has paid for itself; the cache's size per 1k frames. Data loading is not timed (the same either way:
     the data loader still decodes the frames, the cache checks them against its thumbnails).
  2. counted (torch.utils.flop_counter): the encoder FLOPs of stabilityai/sd-vae-ft-mse (its architecture,
     random weights) per 256 px image, and PAD XL/2's training step FLOPs per sample at 256 px without
     them; the share of a training step the k+1=4 encodes take, i.e. the speed-up the cache allows.

Usage (from the repo root):
    HF_HUB_OFFLINE=1 .venv/bin/python benchmarks/bench_latent_cache.py
    HF_HUB_OFFLINE=1 .venv/bin/python benchmarks/bench_latent_cache.py --quick --skip_xl
"""

from __future__ import annotations

import argparse
import contextlib
import os
import platform
import shutil
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")

import torch  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
from common import DISTURBED, MODE, flop_counter, foreign_summary, measure  # noqa: E402

from lerobot_pad.datasets.toy import TOY_REPO_ID, make_toy_dataset  # noqa: E402

# stabilityai/sd-vae-ft-mse's config.json (the architecture; the weights here are random)
SD_VAE = dict(
    in_channels=3, out_channels=3, down_block_types=("DownEncoderBlock2D",) * 4,
    up_block_types=("UpDecoderBlock2D",) * 4, block_out_channels=(128, 256, 512, 512), layers_per_block=2,
    latent_channels=4, norm_num_groups=32, sample_size=256, scaling_factor=0.18215,
)


def small_vae(channels: tuple[int, ...]):
    from diffusers import AutoencoderKL

    torch.manual_seed(0)
    return AutoencoderKL(
        in_channels=3, out_channels=3, down_block_types=("DownEncoderBlock2D",) * len(channels),
        up_block_types=("UpDecoderBlock2D",) * len(channels), block_out_channels=channels, layers_per_block=1,
        latent_channels=4, norm_num_groups=8, sample_size=128, scaling_factor=0.18215,
    )


def make_policy(meta, vae_dir: Path, cache: str | None, args):
    from lerobot.configs.types import FeatureType

    from lerobot_pad import PadConfig, PadPolicy
    from lerobot_pad.compat import dataset_to_policy_features

    features = dataset_to_policy_features(meta.features)
    config = PadConfig(
        device="cpu", model_size=args.preset, image_encoder="sd-vae", vae=str(vae_dir), image_size=args.image_size,
        latent_cache=cache or "off", latent_cache_dtype=args.dtype,
        input_features={k: f for k, f in features.items() if f.type is not FeatureType.ACTION},
        output_features={k: f for k, f in features.items() if f.type is FeatureType.ACTION},
    )
    torch.manual_seed(0)
    return PadPolicy(config, dataset_stats=meta.stats, dataset_meta=meta)


def batches(root: Path, config, n: int, batch_size: int) -> list[dict]:
    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata

    meta = LeRobotDatasetMetadata(TOY_REPO_ID, root=root)
    dataset = LeRobotDataset(TOY_REPO_ID, root=root, delta_timestamps=resolve_delta_timestamps(config, meta))
    loader = torch.utils.data.DataLoader(dataset, batch_size=batch_size, shuffle=True, drop_last=True,
                                         generator=torch.Generator().manual_seed(0))
    out = []
    for batch in loader:
        out.append(batch)
        if len(out) == n:
            break
    return out


def cycling(step, items: list[dict]):
    state = {"i": 0}

    def run():
        step(items[state["i"] % len(items)])
        state["i"] += 1

    return run


def measured(args) -> dict:
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    tmp = Path(tempfile.mkdtemp(prefix="bench_latent_cache_"))
    root = tmp / "toy"
    with contextlib.redirect_stderr(open(os.devnull, "w")):  # noqa: SIM115 - the writer's progress bars
        make_toy_dataset(root, episodes=args.episodes, length=args.length, image_size=args.image_size)
    meta = LeRobotDatasetMetadata(TOY_REPO_ID, root=root)
    vae = small_vae(tuple(int(c) for c in args.vae_channels.split(",")))
    vae.save_pretrained(tmp / "vae")

    off = make_policy(meta, tmp / "vae", None, args)
    on = make_policy(meta, tmp / "vae", str(tmp / "cache"), args)
    on.load_state_dict(off.state_dict())
    data = batches(root, off.config, args.n_batches, args.batch_size)

    t0 = time.perf_counter()
    with contextlib.redirect_stderr(open(os.devnull, "w")):  # noqa: SIM115
        _ = on.inputs.sample_latents(data[0]).image  # builds the cache (what the first training step does)
    build_s = time.perf_counter() - t0
    store = on.inputs.latent_cache.store

    # same batches, same seed: the same loss with and without the cache
    torch.manual_seed(1)
    loss_off = off.forward(data[0])[0].item()
    torch.manual_seed(1)
    loss_on = on.forward(data[0])[0].item()

    results = {}
    for name, policy in (("off", off), ("on", on)):
        policy.train()
        optimizer = torch.optim.AdamW(policy.get_optim_params(), lr=1e-4)

        def full(batch, policy=policy, optimizer=optimizer):
            loss, _ = policy.forward(batch)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(policy.parameters(), 1.0)
            optimizer.step()
            optimizer.zero_grad(set_to_none=True)

        results[name] = measure(cycling(full, data), args.warmup, args.repeats, inner=args.inner)
    counter = flop_counter()
    with counter, torch.no_grad():
        off.encoders.image.encode(torch.rand(1, 3, args.image_size, args.image_size))
    encode_flops = counter.get_total_flops()
    counter = flop_counter()
    with counter:
        loss, _ = on.forward(data[0])
        loss.backward()
    step_flops = counter.get_total_flops() / args.batch_size
    on.zero_grad(set_to_none=True)
    sizes = {}
    for dtype, nbytes in (("float16", 2), ("float32", 4)):
        latent = store.latents.shape[1:]
        per_frame = nbytes * latent[0] * latent[1] * latent[2] + 2 * store.thumbnails[0].size
        sizes[dtype] = per_frame * 1000 / 1e6
    on_disk = sum(p.stat().st_size for p in store.folder.iterdir()) / len(store) * 1000 / 1e6
    return dict(
        off_s=results["off"], on_s=results["on"], build_s=build_s, frames=len(store),
        latent=tuple(store.latents.shape[1:]),
        loss_off=loss_off, loss_on=loss_on, on_disk_mb=on_disk, sizes=sizes, encode_gflops=encode_flops / 1e9,
        dit_gflops=step_flops / 1e9, params=sum(p.numel() for p in on.model.parameters()),
        vae_params=sum(p.numel() for p in vae.parameters()), tmp=tmp, k1=on.config.n_future_frames + 1,
    )


def counted(args) -> dict:
    """sd-vae-ft-mse encoder FLOPs per 256 px image; PAD XL/2's training step FLOPs per sample."""
    from diffusers import AutoencoderKL

    torch.manual_seed(0)
    vae = AutoencoderKL(**SD_VAE).eval()
    counter = flop_counter()
    with counter, torch.no_grad():
        vae.encode(torch.rand(1, 3, 256, 256) * 2 - 1).latent_dist.mode()
    encode = counter.get_total_flops()
    enc_params = sum(p.numel() for p in vae.encoder.parameters()) + sum(p.numel() for p in vae.quant_conv.parameters())
    del vae
    out = dict(encode_gflops=encode / 1e9, encoder_params=enc_params)
    if args.skip_xl:
        return out

    from lerobot.configs.types import FeatureType, PolicyFeature

    from lerobot_pad import PadConfig, PadPolicy
    from lerobot_pad.latents.training import SampleLatents

    with tempfile.TemporaryDirectory() as tmp:
        small_vae((8, 8, 8, 8)).save_pretrained(tmp)  # x8 like sd-vae: the DiT sees 32x32x4 latents at 256 px
        inputs = {
            "observation.image": PolicyFeature(FeatureType.VISUAL, (3, 256, 256)),
            "observation.state": PolicyFeature(FeatureType.STATE, (4,)),
        }
        config = PadConfig(
            device="cpu", model_size="XL/2", image_encoder="sd-vae", vae=tmp, image_size=256,
            text_encoder="sentence-transformers/all-MiniLM-L6-v2", input_features=inputs,
            output_features={"action": PolicyFeature(FeatureType.ACTION, (4,))},
        )
        policy = PadPolicy(config)
    s = policy.spec
    k1 = config.n_future_frames + 1
    batch = {
        "observation.image": torch.rand(1, k1, 3, 256, 256),
        "observation.state": torch.rand(1, k1, 4),
        "action": torch.rand(1, config.action_horizon, 4),
        "task": ["open the drawer"],
    }
    policy.encoders.text(batch["task"])  # the text embedding is cached per instruction
    latents = torch.randn(1, k1, s.latent_channels, s.latent_size, s.latent_size)
    policy.inputs.sample_latents = lambda batch: SampleLatents(latents, None, None)  # what the cache serves
    counter = flop_counter()
    with counter:
        loss, _ = policy.forward(batch)
        loss.backward()
    out.update(
        dit_gflops=counter.get_total_flops() / 1e9, dit_params=sum(p.numel() for p in policy.model.parameters()),
        tokens=s.num_tokens, k1=k1,
    )
    return out


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--preset", default="tiny", help="PAD model_size of the measured runs")
    p.add_argument("--image_size", type=int, default=128)
    p.add_argument("--vae_channels", default="32,64,128,128", help="block_out_channels of the small random VAE")
    p.add_argument("--dtype", default="float16", choices=["float16", "float32"])
    p.add_argument("--batch_size", type=int, default=8)
    p.add_argument("--episodes", type=int, default=4)
    p.add_argument("--length", type=int, default=32)
    p.add_argument("--n_batches", type=int, default=4, help="distinct dataset batches cycled through")
    p.add_argument("--quick", action="store_true")
    p.add_argument("--skip_xl", action="store_true", help="do not count PAD XL/2's FLOPs (5 GB, about a minute)")
    p.add_argument("--budget", type=float, default=30.0,
                   help="seconds a measurement may spend redoing disturbed repeats")
    args = p.parse_args(argv)
    args.repeats, args.warmup, args.inner = (3, 1, 1) if args.quick else (5, 2, 2)
    return args


def main(argv=None) -> None:
    args = parse_args(argv)
    MODE["budget"] = args.budget
    command = " ".join(["HF_HUB_OFFLINE=1 .venv/bin/python benchmarks/bench_latent_cache.py",
                        *(sys.argv[1:] if argv is None else argv)])
    start = time.perf_counter()
    m = measured(args)
    shutil.rmtree(m["tmp"], ignore_errors=True)
    c = counted(args)
    b = args.batch_size
    print("\n## Results\n")
    print(f"Command: `{command}`  ")
    foreign, redone = foreign_summary()
    print(
        f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, torch {torch.__version__}, "
        f"{torch.get_num_threads()} threads. Medians of {args.repeats} repeats after warm-up; other processes used "
        f"{foreign:.2f} cores on average during them, {100 * redone:.0f}% of the repeats were redone, "
        f"{len(DISTURBED)} measurements stayed disturbed.\n"
    )
    print(f"### Measured: PAD {args.preset} @{args.image_size}px, batch {b}, small random AutoencoderKL "
          f"{args.vae_channels} ({m['vae_params'] / 1e6:.2f}M params, latent {m['latent']})\n")
    print("| image latents | samples/s | ms/step | ratio |")
    print("|---|---:|---:|---:|")
    print(f"| encoded every step (latent_cache=off) | {b / m['off_s']:.1f} | {m['off_s'] * 1e3:.0f} | 1.00 |")
    print(f"| read from the cache ({args.dtype}) | {b / m['on_s']:.1f} | {m['on_s'] * 1e3:.0f} | "
          f"{m['off_s'] / m['on_s']:.2f} |")
    saved = m["off_s"] - m["on_s"]
    print(
        f"\nBuilding the cache ({m['frames']} frames): {m['build_s']:.2f} s = {m['build_s'] / m['off_s']:.1f} uncached "
        f"steps; it has paid for itself after {m['build_s'] / saved:.0f} steps" if saved > 0 else ""
    )
    print(f"Loss of the same batch and seed: {m['loss_off']:.6f} encoded, {m['loss_on']:.6f} cached ({args.dtype}).")
    print(f"Counted: encoder {m['encode_gflops']:.3f} GFLOP/frame x {m['k1']} frames per sample; "
          f"PAD {args.preset} training step (forward+backward) {m['dit_gflops']:.2f} GFLOP/sample.\n")
    print("### Cache size per 1k frames (latents + 8x8 thumbnails)\n")
    print("| latent | float16 | float32 |")
    print("|---|---:|---:|")
    print(f"| {m['latent']} (measured run; on disk {m['on_disk_mb']:.2f} MB) | {m['sizes']['float16']:.2f} MB | "
          f"{m['sizes']['float32']:.2f} MB |")
    sd = 4 * 32 * 32
    print(f"| (4, 32, 32) (sd-vae-ft-mse @256px) | {(2 * sd + 384) / 1e3:.2f} MB | {(4 * sd + 384) / 1e3:.2f} MB |")
    print("\n### Counted: the paper's setup (sd-vae-ft-mse @256px, k+1=4 frames per sample)\n")
    print(f"sd-vae-ft-mse encoder ({c['encoder_params'] / 1e6:.1f}M params): **{c['encode_gflops']:.1f} GFLOP per "
          f"256 px image**, {4 * c['encode_gflops']:.0f} GFLOP per sample (4 frames).")
    if "dit_gflops" in c:
        enc = c["k1"] * c["encode_gflops"]
        total = enc + c["dit_gflops"]
        print(
            f"PAD XL/2 ({c['dit_params'] / 1e6:.0f}M params, {c['tokens']} tokens) training step, forward + backward: "
            f"**{c['dit_gflops']:.0f} GFLOP per sample** without the encoder.\n\n"
            f"| per sample | GFLOP | share |\n|---|---:|---:|\n"
            f"| {c['k1']} VAE encodes | {enc:.0f} | {100 * enc / total:.0f}% |\n"
            f"| DiT forward + backward | {c['dit_gflops']:.0f} | {100 * c['dit_gflops'] / total:.0f}% |\n"
            f"| step without the cache | {total:.0f} | 100% |\n\n"
            f"With the cache a step costs {100 * c['dit_gflops'] / total:.0f}% of the FLOPs: up to "
            f"{total / c['dit_gflops']:.2f}x the training samples/s at equal FLOP/s (the encodes run without "
            "autograd; the AdamW update, about 16 FLOP per parameter per step, is not per sample and not counted)."
        )
    print(f"\nTotal benchmark time: {time.perf_counter() - start:.0f} s")


if __name__ == "__main__":
    with contextlib.suppress(KeyboardInterrupt):
        main()
