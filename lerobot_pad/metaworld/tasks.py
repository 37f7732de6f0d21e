"""Meta-World task names, difficulty groups and instructions, as LeRobot's Meta-World env knows them.

The task list, the difficulty groups (easy, medium, hard, very_hard) and the env's own task descriptions
are the ones LeRobot's Meta-World env loads from its `metaworld_config.json`,
so a name valid here is valid for `lerobot-eval --env.type=metaworld --env.task=...`. This module reads
that file itself rather than importing the env module, which imports mujoco: mujoco fixes its OpenGL
backend (MUJOCO_GL) on import, and fails on import when that backend is missing.

The PAD paper conditions on short instructions of its own ("press the button", ...); its table names
Meta-World v2 tasks, and `PAPER_INSTRUCTIONS` maps them onto the v3 tasks LeRobot's env runs
(metaworld 3).
"""

from __future__ import annotations

from lerobot_pad.compat import metaworld_config
from lerobot_pad.metaworld.constants import INSTRUCTION_SOURCES, InstructionSource  # noqa: F401 (re-exported)

_LEROBOT_METAWORLD_CONFIG = metaworld_config()
TASK_NAME_TO_ID: dict[str, int] = _LEROBOT_METAWORLD_CONFIG["TASK_NAME_TO_ID"]
TASK_DESCRIPTIONS: dict[str, str] = _LEROBOT_METAWORLD_CONFIG["TASK_DESCRIPTIONS"]
DIFFICULTY_TO_TASKS: dict[str, list[str]] = _LEROBOT_METAWORLD_CONFIG["DIFFICULTY_TO_TASKS"]

# Every task LeRobot's env can run, in LeRobot's task-id order (the `task_id` of its datasets).
ALL_TASKS: tuple[str, ...] = tuple(sorted(TASK_NAME_TO_ID, key=TASK_NAME_TO_ID.__getitem__))

# Difficulty groups as LeRobot's env defines them, plus the whole benchmark under two names.
TASK_GROUPS: dict[str, tuple[str, ...]] = {
    **{group: tuple(tasks) for group, tasks in DIFFICULTY_TO_TASKS.items()},
    "all": ALL_TASKS,
    "mt50": ALL_TASKS,
}

# The PAD paper's instruction for each Meta-World v2 task (its appendix table), as data.
PAPER_INSTRUCTIONS_V2: dict[str, str] = {
    "assembly-v2": "assemble the object",
    "basketball-v2": "shoot the basketball",
    "button-press-topdown-v2": "press the button",
    "button-press-topdown-wall-v2": "press the button",
    "button-press-v2": "press the button",
    "button-press-wall-v2": "press the button",
    "coffee-button-v2": "press the button",
    "coffee-pull-v2": "pull back cup",
    "coffee-push-v2": "push forward cup",
    "dial-turn-v2": "turn the dial",
    "disassemble-v2": "disassemble the object",
    "door-close-v2": "close the door",
    "door-open-v2": "open the door",
    "drawer-close-v2": "close the drawer",
    "drawer-open-v2": "open the drawer",
    "faucet-open-v2": "open the faucet",
    "faucet-close-v2": "close the faucet",
    "hammer-v2": "pick up hammer",
    "handle-press-side-v2": "press the handle",
    "handle-press-v2": "press the handle",
    "lever-pull-v2": "pull the lever",
    "peg-insert-side-v2": "insert the peg",
    "peg-unplug-side-v2": "unplug the peg",
    "pick-out-of-hole-v2": "pick red object",
    "pick-place-wall-v2": "pick red object",
    "pick-place-v2": "pick red object",
    "push-v2": "pick red object",
    "plate-slide-v2": "slide forward plate",
    "plate-slide-side-v2": "slide side plate",
    "plate-slide-back-v2": "slide back plate",
    "plate-slide-back-side-v2": "slide back plate",
    "soccer-v2": "kick the soccer",
    "stick-push-v2": "push the stick",
    "stick-pull-v2": "pull the stick",
    "push-wall-v2": "push the object",
    "reach-wall-v2": "reach red object",
    "reach-v2": "reach red object",
    "shelf-place-v2": "place blue object",
    "sweep-into-v2": "sweep brown box",
    "sweep-v2": "sweep brown box",
    "window-open-v2": "open the window",
    "window-close-v2": "close the window",
    "bin-picking-v2": "pick green object",
    "box-close-v2": "close the box",
    "door-lock-v2": "lock the door",
    "door-unlock-v2": "unlock the door",
    "hand-insert-v2": "put box into hole",
    "handle-pull-side-v2": "pull the handle",
    "handle-pull-v2": "pull the handle",
    "push-back-v2": "push back object",
}


def v2_to_v3(task: str) -> str:
    """The metaworld 3 name of a Meta-World v2 task: "reach-v2" -> "reach-v3"."""
    return task.removesuffix("-v2") + "-v3"


PAPER_INSTRUCTIONS: dict[str, str] = {v2_to_v3(task): text for task, text in PAPER_INSTRUCTIONS_V2.items()}


class UnknownTaskError(ValueError):
    """A task or group name that LeRobot's Meta-World env does not know."""


def resolve_tasks(spec: str) -> list[str]:
    """The Meta-World tasks named by `spec`, in order and without repeats.

    Args:
        spec: Comma-separated task names ("reach-v3"; LeRobot's "metaworld-reach-v3" form is accepted
            too) and group names ("easy", "medium", "hard", "very_hard", or "all" / "MT50" for the 50
            tasks; groups are case-insensitive).

    Raises:
        UnknownTaskError: A name is neither a task nor a group; the message lists the valid ones.
    """
    names = [name.strip() for name in spec.split(",") if name.strip()]
    if not names:
        raise UnknownTaskError(f"No Meta-World task given. {_valid_names_hint()}")
    tasks: list[str] = []
    for name in names:
        for task in _expand(name):
            if task not in tasks:
                tasks.append(task)
    return tasks


def _expand(name: str) -> tuple[str, ...]:
    if name.lower() in TASK_GROUPS:
        return TASK_GROUPS[name.lower()]
    task = name.removeprefix("metaworld-")
    if task in TASK_NAME_TO_ID:
        return (task,)
    if task.endswith("-v2") and v2_to_v3(task) in TASK_NAME_TO_ID:
        raise UnknownTaskError(
            f"Unknown Meta-World task {name!r}: LeRobot's env runs metaworld 3, whose tasks end in -v3; "
            f"use {v2_to_v3(task)!r}."
        )
    raise UnknownTaskError(f"Unknown Meta-World task or group {name!r}. {_valid_names_hint()}")


def _valid_names_hint() -> str:
    groups = ", ".join([*DIFFICULTY_TO_TASKS, "all (or MT50)"])
    return f"Valid groups: {groups}. Valid tasks: {', '.join(ALL_TASKS)}."


def task_instruction(task: str, source: InstructionSource) -> str:
    """The instruction recorded as the `task` string of `task`'s episodes.

    Args:
        task: A Meta-World v3 task name.
        source: "env" for the task description LeRobot's env gives the policy at evaluation time
            (`MetaworldEnv.task_description`), "paper" for the PAD paper's short instruction.
    """
    if source == "env":
        return TASK_DESCRIPTIONS[task]
    if source == "paper":
        return PAPER_INSTRUCTIONS[task]
    raise ValueError(f"Unknown instruction source {source!r}; use one of {', '.join(INSTRUCTION_SOURCES)}.")
