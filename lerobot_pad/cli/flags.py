"""Flags this project's wrappers of LeRobot's CLIs (lerobot-pad-eval, lerobot-pad-train) take out of the
argument list before LeRobot's draccus parser, which refuses flags it does not know, reads the rest."""

from __future__ import annotations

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
