"""What every foreign-checkpoint converter shares: the safe loader, the one-line errors, the tensor
map that checks shapes, and the report table.

    load_checkpoint : torch.load(weights_only=True) with an allow-list (argparse.Namespace only): a file
                      that pickles anything else is refused, never unpickled blindly
    TensorMap       : the converted JointDiT state dict being filled; every put() checks the shape and
                      records a report row (loaded / adapted / dropped / checked); `apply` loads it and
                      records what stays initialised
    Report          : the table printed by lerobot-pad-import-checkpoint
"""

from __future__ import annotations

import argparse
import pickle
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn

ALLOWED_GLOBALS = (argparse.Namespace,)  # besides tensors, containers, numbers and strings


class ConversionError(ValueError):
    """A foreign checkpoint that cannot be converted; the message is one line naming the problem."""


def load_checkpoint(path: str | Path) -> Any:
    """The object torch.save wrote to `path`, read with `weights_only=True`: tensors, dicts, lists,
    numbers, strings and argparse.Namespace (the authors' "args"). Anything else is refused."""
    path = Path(path)
    if not path.is_file():
        raise ConversionError(f"No checkpoint file at {path}.")
    try:
        with torch.serialization.safe_globals(list(ALLOWED_GLOBALS)):
            return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as e:
        found = re.search(r"GLOBAL ([\w.]+)", str(e))
        what = found.group(1) if found else "an object"
        raise ConversionError(
            f"{path} pickles {what}, which is not on the allow-list (tensors, containers, numbers, strings, "
            "argparse.Namespace): refusing to unpickle it; re-save the file with only tensors and plain "
            "values (e.g. torch.save({'model': state_dict, 'args': vars(args)}, ...))."
        ) from None


def namespace_dict(args: Any) -> dict[str, Any]:
    """The authors' "args" (an argparse.Namespace, or a dict if re-saved) as a dict; {} when absent."""
    if args is None:
        return {}
    if isinstance(args, argparse.Namespace):
        return vars(args)
    if isinstance(args, dict):
        return dict(args)
    raise ConversionError(f"The checkpoint's 'args' is a {type(args).__name__}, expected an argparse.Namespace.")


def shape(t: Tensor | tuple) -> tuple[int, ...]:
    return tuple(t.shape) if isinstance(t, Tensor) else tuple(t)


def fmt(s: tuple[int, ...]) -> str:
    return "(" + ", ".join(map(str, s)) + ")"


def check_fits(pairs: list[tuple[str, tuple[int, ...], tuple[int, ...], str]]) -> None:
    """pairs: (checkpoint key, its shape, the shape this config needs there, the config fields that decide
    it). Raises a one-line ConversionError at the first that differs."""
    for key, have, need, why in pairs:
        if tuple(have) != tuple(need):
            raise ConversionError(
                f"The checkpoint does not fit this config: {key} is {fmt(have)} in the file but the config "
                f"({why}) needs {fmt(need)}; drop the size flags to take the file's sizes, or pick the model "
                "size the file was trained with."
            )


@dataclass
class Row:
    target: str  # PAD tensor (or "-")
    source: str  # checkpoint tensor (or "-")
    status: str  # loaded | adapted | initialised | dropped | checked
    how: str = ""


@dataclass
class Report:
    rows: list[Row] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    def add(self, target: str, source: str, status: str, how: str = "") -> None:
        self.rows.append(Row(target, source, status, how))

    def count(self, status: str) -> int:
        return sum(1 for r in self.rows if r.status == status)

    def table(self) -> str:
        """Rows that differ only by a block index are merged ("blocks.*.attn.qkv.weight x28")."""
        merged: dict[tuple[str, str, str, str], int] = {}
        for r in self.rows:
            key = (_star(r.target), _star(r.source), r.status, r.how)
            merged[key] = merged.get(key, 0) + 1
        lines = [(t + (f" x{n}" if n > 1 else ""), s, st, how) for (t, s, st, how), n in merged.items()]
        header = ("PAD tensor", "checkpoint tensor", "status", "how")
        widths = [max(len(x[i]) for x in [header, *lines]) for i in range(3)]
        out = [
            "  ".join(x[i].ljust(widths[i]) for i in range(3)) + "  " + x[3] for x in [header, *lines]
        ]
        out.insert(1, "-" * min(110, sum(widths) + 10))
        summary = ", ".join(f"{self.count(s)} {s}" for s in ("loaded", "adapted", "initialised", "dropped", "checked"))
        out.append(f"tensors: {summary}")
        out.extend(f"note: {n}" for n in self.notes)
        return "\n".join(line.rstrip() for line in out)


def _star(name: str) -> str:
    return re.sub(r"^blocks\.\d+\.", "blocks.*.", name)


class TensorMap:
    """The state dict of a JointDiT being filled from a foreign checkpoint, shape-checked."""

    def __init__(self, model: nn.Module, source: dict[str, Tensor], report: Report):
        self.model = model
        self.own = model.state_dict()
        self.source = source
        self.report = report
        self.new: dict[str, Tensor] = {}
        self.used: set[str] = set()

    def get(self, key: str) -> Tensor:
        if key not in self.source:
            raise ConversionError(f"The checkpoint has no tensor {key!r}: is it the right --format?")
        self.used.add(key)
        return self.source[key].float()

    def put(self, target: str, value: Tensor, source: str, how: str = "", hint: str = "") -> None:
        """Sets PAD tensor `target`; status "loaded" without `how`, "adapted" with it."""
        if target not in self.own:
            raise ConversionError(f"PAD's model has no tensor {target!r} (for {source}): a converter bug or a config without it.")
        need = shape(self.own[target])
        if shape(value) != need:
            raise ConversionError(
                f"The checkpoint does not fit this config: {source} gives {fmt(shape(value))} for {target}, "
                f"which is {fmt(need)} here{'; ' + hint if hint else ''}."
            )
        self.new[target] = value.to(self.own[target].dtype).contiguous()
        self.report.add(target, source, "adapted" if how else "loaded", how)

    def copy(self, target: str, source: str, hint: str = "") -> None:
        self.put(target, self.get(source), source, hint=hint)

    def drop(self, source: str, why: str) -> None:
        if source in self.source:
            self.used.add(source)
            self.report.add("-", source, "dropped", why)

    def check(self, source: str, expected: Tensor, what: str, atol: float = 1e-4) -> None:
        """A fixed table the checkpoint stores and PAD recomputes: they must agree."""
        if source not in self.source:
            return
        value = self.get(source).reshape(expected.shape) if self.get(source).numel() == expected.numel() else None
        if value is None:
            raise ConversionError(
                f"The checkpoint does not fit this config: {source} is {fmt(shape(self.source[source]))} but "
                f"PAD's {what} is {fmt(shape(expected))}."
            )
        diff = (value - expected.float()).abs().max().item()
        if diff > atol:
            raise ConversionError(
                f"{source} differs from PAD's {what} (max |diff| {diff:.3g}): the file was trained with other "
                "positions, which PAD's fixed table cannot represent."
            )
        self.report.add("-", source, "checked", f"equals PAD's fixed {what} (max |diff| {diff:.1e})")

    def apply(self) -> None:
        """Loads the filled tensors; the rest keep the model's initialisation (reported). Checkpoint
        tensors no rule used are reported as dropped."""
        for key in sorted(set(self.source) - self.used):
            self.report.add("-", key, "dropped", "unknown to this converter")
        for key, value in self.own.items():
            if key not in self.new:
                zero = not value.is_floating_point() or not value.any()
                self.report.add(key, "-", "initialised", "zero (the paper: new layers start at zero)" if zero
                                else "PAD's fresh initialisation (xavier / DiT's)")
        self.model.load_state_dict(self.new, strict=False)
