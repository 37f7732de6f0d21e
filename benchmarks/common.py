"""What the benchmarks share: CPU timing that notices other load on the machine, FLOP counting, and PAD
and diffusion-policy models and synthetic batches of Meta-World shapes. Imported by the bench_*.py
scripts, which run from the repository root as `python benchmarks/bench_<x>.py` (their folder is then
on sys.path)."""

from __future__ import annotations

import math
import os
import statistics
import time
import warnings
from dataclasses import dataclass, field

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")

import torch  # noqa: E402
from lerobot.configs.types import FeatureType, PolicyFeature  # noqa: E402
from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig  # noqa: E402
from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy, SpatialSoftmax  # noqa: E402
from lerobot.policies.utils import get_output_shape  # noqa: E402
from torch import nn  # noqa: E402
from torch.utils.flop_counter import FlopCounterMode, sdpa_backward_flop_count, sdpa_flop_count  # noqa: E402

from lerobot_pad.configuration_pad import PadConfig  # noqa: E402
from lerobot_pad.modeling_pad import PadPolicy  # noqa: E402

STATE_DIM = 4  # Meta-World: hand xyz + gripper
ACTION_DIM = 4
TASKS = ["reach the goal", "push the puck to the goal", "press the button from the top", "open the drawer"]

# Diffusion-policy configurations matched to the PAD presets' trainable parameter counts.
# backbone_layers: how many of resnet18's four stages are kept (4 = LeRobot's unmodified resnet18;
# fewer: the backbone is cut after that stage and the spatial-softmax pool rebuilt for its feature map,
# since resnet18 alone, 11.2M, is 8x PAD tiny). down_dims: the 1-D U-Net widths.
DP_MATCH = {
    "tiny": dict(backbone_layers=2, down_dims=(24, 48, 96)),
    "small": dict(backbone_layers=4, down_dims=(32, 64, 128)),
}
# Tried in this order for other presets: the first within --match_tolerance, else the closest.
DP_CANDIDATES = [
    dict(backbone_layers=b, down_dims=d)
    for b in (4, 3, 2)
    for d in ((32, 64, 128), (64, 128, 256), (128, 256, 512), (256, 512, 1024), (512, 1024, 2048))
]
RESNET_STAGE_END = {1: 5, 2: 6, 3: 7, 4: 8}  # children of resnet18 minus (avgpool, fc): conv1 bn1 relu maxpool l1..l4


# ------------------------------------------------------------------------------------------------------
# timing helpers
# ------------------------------------------------------------------------------------------------------
def _cpu_ticks() -> tuple[int, int]:
    """(busy ticks of the whole machine, ticks of this process) from /proc; (0, 0) elsewhere."""
    try:
        with open("/proc/stat") as f:
            values = [int(v) for v in f.readline().split()[1:]]
        with open("/proc/self/stat") as f:
            mine = f.read().rsplit(")", 1)[1].split()
        return sum(values) - values[3] - values[4], int(mine[11]) + int(mine[12])
    except (OSError, IndexError, ValueError):
        return 0, 0


TICK = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
MAX_FOREIGN = 0.3  # cores other processes may use during a repeat that is kept
# clock: "wall" (perf_counter, the default) or "cpu" (thread CPU time: with --threads 1 it does not
# count the time other processes hold the core). budget: seconds one measurement may spend redoing
# disturbed repeats / waiting for quiet.
MODE = {"clock": "wall", "budget": 15.0}
FOREIGN = []  # (seconds, cores used by other processes) of every timed repeat
DISTURBED = []  # one entry per measurement that could not get enough undisturbed repeats


def _foreign_cores(window: float) -> float:
    busy0, mine0 = _cpu_ticks()
    time.sleep(window)
    busy1, mine1 = _cpu_ticks()
    return max(0.0, ((busy1 - busy0) - (mine1 - mine0)) / TICK / window)


def measure(fn, warmup: int, repeats: int, inner: int = 1) -> float:
    """Median over `repeats` of the mean time of `inner` calls, in seconds.

    The machine may be shared: with 2 OpenMP threads on 2 cores, another process busy on one core
    slows small ops down 10-50x. A repeat during which other processes used more than MAX_FOREIGN
    cores is dropped and redone after waiting for quiet, within MODE["budget"] seconds; if too few
    clean repeats remain the measurement is marked disturbed and the fastest repeats are used.
    """
    clock = time.thread_time if MODE["clock"] == "cpu" else time.perf_counter
    for _ in range(warmup):
        fn()
    clean, dirty = [], []
    start = time.perf_counter()
    while len(clean) < repeats:
        busy0, mine0 = _cpu_ticks()
        w0, t0 = time.perf_counter(), clock()
        for _ in range(inner):
            fn()
        dt, wall = clock() - t0, time.perf_counter() - w0
        busy1, mine1 = _cpu_ticks()
        foreign = max(0.0, ((busy1 - busy0) - (mine1 - mine0)) / TICK / wall)
        FOREIGN.append((wall, foreign))
        ok = foreign <= MAX_FOREIGN or MODE["clock"] == "cpu"
        (clean if ok else dirty).append(dt / inner)
        if time.perf_counter() - start > MODE["budget"]:
            break
        if not ok:  # wait (briefly) for the other processes to go quiet
            while time.perf_counter() - start < MODE["budget"] and _foreign_cores(0.25) > MAX_FOREIGN:
                pass
    if len(clean) >= repeats:
        return statistics.median(clean)
    DISTURBED.append(1)
    return statistics.median(sorted(clean + dirty)[: max(1, repeats)])


def foreign_summary() -> tuple[float, float]:
    """(mean cores used by other processes over the timed repeats, share of repeats dropped)."""
    total = sum(dt for dt, _ in FOREIGN) or 1.0
    dropped = sum(f > MAX_FOREIGN for _, f in FOREIGN) if MODE["clock"] == "wall" else 0
    return sum(dt * f for dt, f in FOREIGN) / total, dropped / max(1, len(FOREIGN))


def n_trainable(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters() if p.requires_grad)


def flop_counter() -> FlopCounterMode:
    # On the CPU, SDPA dispatches to a flash kernel the counter does not know: count it as SDPA.
    def forward(query, key, value, *args, out_shape=None, **kwargs):
        return sdpa_flop_count(query, key, value)

    def backward(grad_out, query, key, value, *args, out_shape=None, **kwargs):
        return sdpa_backward_flop_count(grad_out, query, key, value)

    custom = {}
    for name, formula in (
        ("_scaled_dot_product_flash_attention_for_cpu", forward),
        ("_scaled_dot_product_flash_attention_for_cpu_backward", backward),
    ):
        op = getattr(torch.ops.aten, name, None)
        if op is not None:
            custom[op] = formula
    return FlopCounterMode(display=False, custom_mapping=custom)


def matmul_gflops(n: int, warmup: int, repeats: int) -> float:
    a, b = torch.randn(n, n), torch.randn(n, n)
    t = measure(lambda: torch.mm(a, b), warmup, repeats, inner=2)
    return 2 * n**3 / t / 1e9


# ------------------------------------------------------------------------------------------------------
# policies and batches
# ------------------------------------------------------------------------------------------------------
def features(image_size: int):
    inputs = {
        "observation.image": PolicyFeature(type=FeatureType.VISUAL, shape=(3, image_size, image_size)),
        "observation.state": PolicyFeature(type=FeatureType.STATE, shape=(STATE_DIM,)),
    }
    outputs = {"action": PolicyFeature(type=FeatureType.ACTION, shape=(ACTION_DIM,))}
    return inputs, outputs


def make_pad(model_size: str, image_size: int | None, **overrides) -> PadPolicy:
    probe = PadConfig(model_size=model_size, image_size=image_size, device="cpu")
    size = image_size or probe.image_size
    inputs, outputs = features(size)
    config = PadConfig(
        model_size=model_size, image_size=size, input_features=inputs, output_features=outputs, device="cpu",
        **overrides,
    )
    return PadPolicy(config)


def make_dp(image_size: int, backbone_layers: int, down_dims: tuple[int, ...], **overrides) -> DiffusionPolicy:
    inputs, outputs = features(image_size)
    config = DiffusionConfig(
        input_features=inputs, output_features=outputs, device="cpu", down_dims=tuple(down_dims),
        pretrained_backbone_weights=None, use_group_norm=True, **overrides
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        policy = DiffusionPolicy(config)
    if backbone_layers < 4:
        enc = policy.diffusion.rgb_encoder
        enc.backbone = enc.backbone[: RESNET_STAGE_END[backbone_layers]]
        feature_map = get_output_shape(enc.backbone, (1, 3, image_size, image_size))[1:]
        enc.pool = SpatialSoftmax(feature_map, num_kp=config.spatial_softmax_num_keypoints)
    return policy


def match_dp(model_size: str, image_size: int, target: int, tolerance: float, override: dict | None):
    """A diffusion policy whose trainable parameter count is close to `target`."""
    if override:
        spec = override
    elif model_size in DP_MATCH:
        spec = DP_MATCH[model_size]
    else:
        best, best_err = None, math.inf
        for cand in DP_CANDIDATES:
            err = abs(math.log(n_trainable(make_dp(image_size, **cand)) / target))
            if err <= math.log(tolerance):
                best = cand
                break
            if err < best_err:
                best, best_err = cand, err
        spec = best
    return make_dp(image_size, **spec), spec


def pad_train_batch(policy: PadPolicy, b: int) -> dict:
    c = policy.config
    s = c.image_size
    return {
        "observation.image": torch.rand(b, c.n_future_frames + 1, 3, s, s),
        "observation.state": torch.rand(b, c.n_future_frames + 1, STATE_DIM) * 2 - 1,
        "action": torch.rand(b, c.action_horizon, ACTION_DIM) * 2 - 1,
        "task": [TASKS[i % len(TASKS)] for i in range(b)],
    }


def pad_obs(policy: PadPolicy) -> dict:
    s = policy.config.image_size
    return {
        "observation.image": torch.rand(1, 3, s, s),
        "observation.state": torch.rand(1, STATE_DIM) * 2 - 1,
        "task": [TASKS[0]],
    }


def dp_train_batch(policy: DiffusionPolicy, b: int, image_size: int) -> dict:
    c = policy.config
    return {
        "observation.image": torch.rand(b, c.n_obs_steps, 3, image_size, image_size),
        "observation.state": torch.rand(b, c.n_obs_steps, STATE_DIM) * 2 - 1,
        "action": torch.rand(b, c.horizon, ACTION_DIM) * 2 - 1,
        "action_is_pad": torch.zeros(b, c.horizon, dtype=torch.bool),
    }


def dp_obs(image_size: int) -> dict:
    return {
        "observation.image": torch.rand(1, 3, image_size, image_size),
        "observation.state": torch.rand(1, STATE_DIM) * 2 - 1,
    }


# ------------------------------------------------------------------------------------------------------
# measurements
# ------------------------------------------------------------------------------------------------------
@dataclass
class Result:
    label: str
    params: int
    train_step_s: float = 0.0
    train_flops: float = 0.0
    default_steps: int = 0
    plan_default_s: float = 0.0
    plan_equal_s: float = 0.0
    call_s: float = 0.0
    n_action_steps: int = 1
    disturbed: bool = False
    notes: dict = field(default_factory=dict)

    @property
    def name(self) -> str:
        return self.label + (" *" if self.disturbed else "")

    def figures(self, batch_size: int, solver: str | None = None) -> dict:
        """What --json writes for this policy."""
        out = {
            "label": self.label, "trainable_params": self.params, "train_samples_per_s": batch_size / self.train_step_s,
            "train_gflop_per_step": self.train_flops / 1e9, "plan_steps": self.default_steps,
            "plan_latency_ms": self.plan_default_s * 1e3, "plan_latency_equal_steps_ms": self.plan_equal_s * 1e3,
            "denoiser_call_ms": self.call_s * 1e3, "actions_per_plan": self.n_action_steps,
            "env_step_ms_amortised": self.plan_default_s * 1e3 / self.n_action_steps, "disturbed": self.disturbed,
        }
        return out | ({"solver": solver} if solver else {})


def timed_into(spent: dict[str, float], key: str, fn):
    """`fn`, adding the seconds of each call to spent[key] (to split a measured run by part)."""

    def wrapper(*args, **kwargs):
        start = time.perf_counter()
        out = fn(*args, **kwargs)
        spent[key] += time.perf_counter() - start
        return out

    return wrapper


def autocast():
    """The --autocast context of every timed forward (training steps and plans of both policies)."""
    return torch.autocast("cpu", dtype=torch.bfloat16, enabled=MODE.get("autocast") == "bf16")


def train_step_fn(policy: nn.Module, batch: dict):
    optimizer = torch.optim.AdamW(policy.get_optim_params(), lr=1e-4, weight_decay=0.0)
    params = [p for g in optimizer.param_groups for p in g["params"]]

    def step():
        with autocast():
            loss, _ = policy.forward(batch)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, 1.0)
        optimizer.step()
        optimizer.zero_grad(set_to_none=True)

    return step


def count_train_flops(policy: nn.Module, batch: dict) -> float:
    counter = flop_counter()
    with counter:
        loss, _ = policy.forward(batch)
        loss.backward()
    policy.zero_grad(set_to_none=True)
    return float(counter.get_total_flops())


def bench_training(policy, batch, args) -> tuple[float, float]:
    policy.train()
    step = train_step_fn(policy, batch)
    t = measure(step, args.warmup, args.repeats, inner=args.train_inner)
    return t, count_train_flops(policy, batch)
