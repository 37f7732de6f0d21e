"""Flag helpers of the console scripts: the flags this project's wrappers of LeRobot's CLIs (lerobot-pad-eval,
lerobot-pad-train) take out of the argument list before LeRobot's draccus parser, which refuses flags it does
not know, reads the rest; and, for the argparse-based scripts, LeRobot's value formats and the refusal of
renamed flags (every command spells a concept as LeRobot does: --dataset.root, --eval.n_episodes, ...)."""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence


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
            parser.error(f"{option_string} is now {renamed[option_string]} (the name every lerobot-pad command "
                         "and LeRobot use)")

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
