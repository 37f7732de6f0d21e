"""Child processes of the project's long-running commands (the recipe, the benchmark): each started in
its own session so that a signal reaches its whole group (a lerobot-train's data workers too), dying with
its parent, optionally pinned to given CPU cores; and stopped with SIGINT, then SIGKILL after a grace."""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Collection, Mapping, Sequence
from pathlib import Path
from typing import Protocol


class Child(Protocol):
    """A started process (a subprocess.Popen or a test's fake)."""

    def poll(self) -> int | None: ...
    def wait(self, timeout: float | None = None) -> int: ...  # raises subprocess.TimeoutExpired
    def send_signal(self, sig: int) -> None: ...


Launch = Callable[..., Child]  # (cmd, env, log, cpus=None)

_PRCTL = ctypes.CDLL(None, use_errno=True).prctl if sys.platform == "linux" else None


def _prepare_child(cpus: Collection[int] | None = None) -> None:
    """In the child, before exec: SIGTERM when the parent dies (even killed), SIGINT back to its default
    (a parent started in the background of a shell ignores SIGINT, and its children would inherit that and
    never save or stop on the interrupt that ends their training), and the CPU cores it may run on."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    if _PRCTL is not None:
        _PRCTL(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    if cpus is not None:
        os.sched_setaffinity(0, cpus)


class ProcessGroup:
    """A child started in its own session; signals go to its whole group (its data workers too)."""

    def __init__(self, popen: subprocess.Popen) -> None:
        self.popen = popen

    def poll(self) -> int | None:
        return self.popen.poll()

    def wait(self, timeout: float | None = None) -> int:
        return self.popen.wait(timeout)

    def send_signal(self, sig: int) -> None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(self.popen.pid, sig)


def sigterm_as_interrupt(signum: int, frame: object) -> None:
    """A SIGTERM handler for a parent of children: the same clean shutdown as Ctrl-C (every child
    interrupted and waited for)."""
    raise KeyboardInterrupt


def child_env(one_thread: bool = True) -> dict[str, str]:
    """The environment of a child torch process: offline, no wandb, no tokenizer threads, EGL rendering;
    `one_thread`: one OpenMP/MKL thread (several torch processes share the cores)."""
    env = dict(os.environ, HF_HUB_OFFLINE="1", WANDB_MODE="disabled", TOKENIZERS_PARALLELISM="false")
    env.setdefault("MUJOCO_GL", "egl")
    if one_thread:
        env.update(OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    return env


def launch_process(cmd: list[str], env: Mapping[str, str], log: Path | None,
                   cpus: Collection[int] | None = None) -> Child:
    """Starts `cmd` in its own session with stdout and stderr to `log` (None: the terminal), on the CPU
    cores `cpus` only (None: any), its descendants too."""
    if cpus is not None and not hasattr(os, "sched_setaffinity"):
        raise OSError("pinning a process to CPU cores needs Linux (os.sched_setaffinity)")
    out = None
    if log is not None:
        log.parent.mkdir(parents=True, exist_ok=True)
        out = log.open("wb")
    try:  # preexec_fn is safe here: the parent starts its children from its one thread
        popen = subprocess.Popen(cmd, env=dict(env), stdin=subprocess.DEVNULL, stdout=out,
                                 stderr=subprocess.STDOUT if out else None, start_new_session=True,
                                 preexec_fn=lambda: _prepare_child(cpus))  # noqa: PLW1509
    finally:
        if out is not None:
            out.close()
    return ProcessGroup(popen)


def stop(children: Sequence[Child], grace: float) -> None:
    """SIGINT to every live child; SIGKILL to those still alive after `grace` s (or at a second Ctrl-C)."""
    live = [c for c in children if c.poll() is None]
    for child in live:
        child.send_signal(signal.SIGINT)
    end = time.monotonic() + grace
    try:
        for child in live:
            try:
                child.wait(max(0.0, end - time.monotonic()))
            except subprocess.TimeoutExpired:
                child.send_signal(signal.SIGKILL)
                child.wait()
    except KeyboardInterrupt:
        for child in live:
            child.send_signal(signal.SIGKILL)
            child.wait()
        raise
