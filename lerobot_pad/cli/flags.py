"""Flag helpers of the console scripts.

`run`: a tool whose settings are a dataclass parses it with LeRobot's parser (`lerobot.configs.parser.wrap`,
draccus underneath, as lerobot-record does): each field is a flag (`--tasks easy` or `--tasks=easy`, nested
ones dotted: `--dataset.root=...`), the comment above it the flag's help. `run` answers --help from the dataclass
alone (draccus without LeRobot: well under a second) and refuses renamed flags with their new spelling
(every command spells a concept as LeRobot does: --dataset.root, --eval.n_episodes, ...).

The rest: the flags this project's wrappers of LeRobot's CLIs (lerobot-pad-eval, lerobot-pad-train) take out
of the argument list before LeRobot's draccus parser, which refuses flags it does not know, reads the rest;
and, for the argparse-based scripts, LeRobot's value formats and the same refusal of renamed flags."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Mapping, Sequence
from typing import Any, TypeVar

R = TypeVar("R")

NEW_NAME = "(the name every lerobot-pad command and LeRobot use)"


def fail(prog: str, message: str) -> None:
    """Exits with status 2 and `message`, as argparse reports a bad command line."""
    print(f"{prog}: error: {message}", file=sys.stderr)
    raise SystemExit(2)


def given(argv: Sequence[str], flag: str) -> int:
    """How many times `flag` is in `argv` (as `--flag`, `--flag value` or `--flag=value`)."""
    return sum(arg == flag or arg.startswith(flag + "=") for arg in argv)


def fold_repeated(argv: Sequence[str], flag: str) -> tuple[list[str], list[str]]:
    """(`argv` with the occurrences of `flag` replaced by one `--flag=[...]`, their values in order). Values
    are written as JSON strings, which draccus (YAML) reads back unchanged, whatever their characters."""
    values, rest, i = [], [], 0
    while i < len(argv):
        arg = argv[i]
        if arg == flag or arg.startswith(flag + "="):
            value, i = (arg.split("=", 1)[1], i + 1) if "=" in arg else (argv[i + 1] if i + 1 < len(argv) else "",
                                                                        i + 2)
            values.append(value)
            continue
        rest.append(arg)
        i += 1
    return [*rest, f"{flag}=[{','.join(json.dumps(v) for v in values)}]"], values


def run(command: Callable[[Any], R], config_class: type, argv: Sequence[str] | None = None, *, prog: str,
        doc: str = "", renamed: Mapping[str, str] | None = None, lists: Mapping[str, str] | None = None) -> R:
    """Runs `command` on the `config_class` instance LeRobot's `parser.wrap()` parses from `argv` (default:
    the command line); `command`'s first parameter is annotated `config_class`, as `parser.wrap` requires.

    Before LeRobot is imported: -h/--help prints `doc` (the tool's examples) and draccus's help of
    `config_class`, then exits; a flag of `renamed` ({old: new}) exits with status 2 naming the new one. A
    flag of `lists` ({flag: example of its list form}) is a list field: draccus takes a list once,
    `--video='[a,b]'`, and would silently keep only the last of a repeated flag, so a repeated one (the
    form the argparse tools took) is read as that list, with a note on stderr showing the list form.
    """
    args = list(sys.argv[1:] if argv is None else argv)
    for old, new in (renamed or {}).items():
        if given(args, old):
            fail(prog, f"{old} is now {new} {NEW_NAME}")
    for flag, example in (lists or {}).items():
        if given(args, flag) > 1:
            args, values = fold_repeated(args, flag)
            print(f"{prog}: {flag} given {len(values)} times, read as the list {args[-1]}: give a list once, as "
                  f"LeRobot's flags take lists, e.g. {example}", file=sys.stderr)
    import draccus

    if "-h" in args or "--help" in args:
        if doc:
            print(doc.strip() + "\n")
        draccus.parse(config_class, args=["--help"], prog=prog)  # exits
    from lerobot.configs import parser  # seconds: after --help

    saved, sys.argv = sys.argv, [prog, *args]  # parser.wrap reads the command line from sys.argv
    try:
        return parser.wrap()(command)()
    except draccus.utils.DecodingError as err:  # LeRobot 0.4 lets it through; 0.7 prints it and exits 1
        fail(prog, str(err))
    finally:
        sys.argv = saved


def take_flag(argv: Sequence[str], flag: str) -> tuple[str | None, list[str]]:
    """(the value of `flag`, given as `--flag=value` or `--flag value`, or None; the other arguments).
    Given twice, the last one counts, as in draccus."""
    value, rest, i = None, [], 0
    while i < len(argv):
        arg = argv[i]
        if arg == flag or arg.startswith(flag + "="):
            if "=" in arg:
                value, i = arg.split("=", 1)[1], i + 1
            else:
                if i + 1 >= len(argv):
                    raise SystemExit(f"{flag} needs a value.")
                value, i = argv[i + 1], i + 2
            continue
        rest.append(arg)
        i += 1
    return value, rest


def answer_help(argv: Sequence[str], doc: str, wrapped: str) -> None:
    """With -h/--help in `argv`: prints `doc` (the wrapper's own flags) and where the rest are listed, then
    exits, without importing LeRobot (whose parser would list only its own flags, after seconds)."""
    if "-h" in argv or "--help" in argv:
        print(doc.strip() + f"\n\nEvery other flag is {wrapped}'s: `{wrapped} --help` lists them.")
        raise SystemExit(0)


def episode_list(text: str) -> list[int]:
    """argparse type of --dataset.episodes, in LeRobot's format: a JSON list of episode indices, e.g.
    `--dataset.episodes="[0,3,5]"` (lerobot-train's --dataset.episodes)."""
    try:
        value = json.loads(text)
    except ValueError:
        value = None
    if (not isinstance(value, list) or not value
            or not all(isinstance(i, int) and not isinstance(i, bool) and i >= 0 for i in value)):
        raise argparse.ArgumentTypeError(
            f"expected a list of episode indices as LeRobot takes it, e.g. --dataset.episodes=\"[0,3,5]\", "
            f"got {text!r}")
    return value


def refuse_renamed(parser: argparse.ArgumentParser, renamed: dict[str, str]) -> None:
    """Makes each old flag of `renamed` ({old: new}) an error that names its new spelling (LeRobot's, shared
    by every lerobot-pad command), instead of argparse's "unrecognized arguments"."""

    class Renamed(argparse.Action):
        def __call__(self, parser, namespace, values, option_string=None):
            parser.error(f"{option_string} is now {renamed[option_string]} {NEW_NAME}")

    for old in renamed:
        parser.add_argument(old, action=Renamed, nargs="?", help=argparse.SUPPRESS)


class Switch(argparse.Action):
    """A yes/no flag, written either way: `--flag` or, as LeRobot's draccus flags take it,
    `--flag=true` / `--flag=false`."""

    WORDS = {"true": True, "1": True, "yes": True, "false": False, "0": False, "no": False}

    def __init__(self, option_strings, dest, default=False, **kwargs):
        super().__init__(option_strings, dest, nargs="?", const=True, default=default, **kwargs)

    def __call__(self, parser, namespace, values, option_string=None):
        if isinstance(values, str):
            if values.lower() not in self.WORDS:
                parser.error(f"{option_string} takes true or false (or no value: true), got {values!r}")
            values = self.WORDS[values.lower()]
        setattr(namespace, self.dest, values)
