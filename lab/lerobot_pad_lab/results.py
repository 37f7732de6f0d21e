"""The fair comparison's results: its raw rows (one per evaluated episode, one per CPU-time checkpoint)
gathered from the benchmark's folders into CSV, the pairing check on the episodes' initial states, the
tuning sweep's winners, and the tables and learning curve built from the rows alone."""

from __future__ import annotations

import csv
import json
import statistics
from collections import defaultdict
from collections.abc import Collection, Iterable, Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

from lerobot_pad.atomic import replacing, write_text
from lerobot_pad.evaluation.episode_log import read_episodes
from lerobot_pad_lab import few_demo
from lerobot_pad_lab.cpu_time import LOAD_FIELDS, read_ledger
from lerobot_pad_lab.jobs import of_checkpoint
from lerobot_pad_lab.paired_difference import differences_markdown, paired_difference
from lerobot_pad_lab.protocol import HELDOUT, METHODS, TUNING, Budget, TrainingRun, frame_side, pose_only_name, sweeps

# cpu_s and mark_minutes are in reference CPU seconds and minutes; cpu_speed is the machine's seconds per
# reference second (lerobot_pad_lab.cpu_speed), empty for a run on a machine that was not measured.
# image_size: the side of the camera frames the policy was given (lerobot-pad-eval --image_size), the stored
# demos'; empty for an evaluation on the env's own 480x480 frames, which does not count. scene: how the env
# rendered (lerobot_pad.metaworld.scene); an episode counts in its split's scene only (empty: the default).
EPISODE_FIELDS = ("split", "method", "config", "seed", "mark_minutes", "step", "cpu_s", "cpu_speed", "task",
                  "episode", "success", "steps", "return", "initial_state", "image_size", "scene")
# The offline figures (lerobot-pad-evaluate-dataset) of a checkpoint, each its error over the model-free
# baseline's: the mean action for actions, copying the current frame for frames (one ratio per future frame).
OFFLINE_FIGURES = ("action_first_ratio", "action_chunk_ratio", "image_ratio", "forward_dynamics_image_ratio",
                   "inverse_dynamics_action_first_ratio")
OFFLINE_FIELDS = ("split", "method", "config", "seed", "mark_minutes", "step", "cpu_s", *OFFLINE_FIGURES)
TRAINING_FIELDS = ("split", "method", "config", "seed", "mark_minutes", "step", "cpu_s", "cpu_speed", "wall_s",
                   "data_s", "update_s")  # then LOAD_FIELDS, once a row has measured them; then MACHINE_FIELD
# The id of the machine a run trained on (lerobot-pad-benchmark's machine.json), once a row has one; empty in
# rows gathered before machines had ids, whose CPU speed alone names their machine.
MACHINE_FIELD = "machine"


def _run_of(row: dict) -> tuple[str, str, int]:
    return row["split"], row["config"], int(row["seed"])


def _run_key(run: TrainingRun) -> tuple[str, str, int]:
    return run.split.name, run.config, run.seed


def is_complete(layout: Any, run: TrainingRun, episodes: Iterable[dict], training: Iterable[dict],
                offline: Iterable[dict] = ()) -> bool:
    """Whether the rows hold all of `run`: a checkpoint at each of its CPU marks, on a machine whose speed was
    measured; at each evaluated mark, every episode of every task of its split, on frames of the demos'
    size; and for a run with offline figures, their row at each mark."""
    key = _run_key(run)
    marks = {float(r["mark_minutes"]) for r in training if _run_of(r) == key and r.get("cpu_speed")}
    if not set(layout.marks(run)) <= marks:
        return False
    if run.offline and not set(layout.marks(run)) <= {float(r["mark_minutes"]) for r in offline if _run_of(r) == key}:
        return False
    ended = defaultdict(set)
    for r in episodes:
        if _run_of(r) == key and run.split.on_its_frames(r, run.frames(layout.budget)):
            ended[float(r["mark_minutes"]), r["task"]].add(int(r["episode"]))
    return all(len(ended[m, t]) >= layout.episodes(run.split) for m in layout.eval_marks(run) for t in run.split.tasks)


# Every split a row can belong to, by name (the few-demo runs have a split of their own).
_SPLITS = {split.name: split for split in (TUNING, HELDOUT, few_demo.FEW_DEMO)}


def _machine_key(speed: float | str) -> float:
    """A measured CPU speed as training rows hold it (`--cpu_speed={:g}`)."""
    return round(float(f"{float(speed):g}"), 6)


Machine = tuple[float, str | None]  # (CPU speed, id): a training row's machine; no id in rows from before ids


def _machine_of(row: dict) -> Machine:
    return _machine_key(row["cpu_speed"]), row.get(MACHINE_FIELD) or None


def _one_machine(machines: Collection[Machine]) -> bool:
    """Whether the machines may be one: one speed, and at most one id (a row from before ids has none)."""
    return len({m[0] for m in machines}) <= 1 and len({m[1] for m in machines} - {None}) <= 1


def _machine(rows: Iterable[dict], key: tuple[str, str, int]) -> Machine | None:
    """The machine a run's training rows record (the one with an id where some have it), None where they
    name several."""
    machines = {_machine_of(r) for r in rows if _run_of(r) == key and r.get("cpu_speed")}
    return max(machines, key=lambda m: m[1] is not None) if machines and _one_machine(machines) else None


def stamp_trained_here(layout: Any, training: Iterable[dict], machine: str) -> list[dict]:
    """The committed training rows, those of a run that have no machine id given this machine's id `machine`
    where this machine's ledger of the run holds every one of their checkpoints (the run trained here)."""
    rows = [dict(r) for r in training]
    runs: dict[tuple[str, str, int], list[dict]] = defaultdict(list)
    for row in rows:
        if not row.get(MACHINE_FIELD) and row["split"] in _SPLITS:
            runs[_run_of(row)].append(row)
    for (split, config, seed), of_run in runs.items():
        run = TrainingRun(_SPLITS[split], of_run[0]["method"], config, seed)
        here = {(c.mark_minutes, c.step, c.cpu_s) for c in read_ledger(layout.train_dir(run))}
        if here and all((r["mark_minutes"], r["step"], r["cpu_s"]) in here for r in of_run):
            for row in of_run:
                row[MACHINE_FIELD] = machine
    return rows


def redone_on_this_machine(layout: Any, runs: Iterable[TrainingRun], committed: Sequence[Sequence[dict]],
                           speed: float, machine: str | None = None) -> set[str]:
    """The names of the runs complete in the `committed` rows that are trained again on this machine (whose
    measured CPU speed is `speed`, whose id is `machine`), so that the runs of one training seed of a split
    are compared on one machine: every complete run of a seed whose runs are not all complete on a single
    machine (or one whose own rows name several), but those made on this one. With an id, a run whose rows
    have none counts as another machine's: stamp those trained here first (`stamp_trained_here`). The
    reference-second calibration (lerobot_pad_lab.cpu_speed) does not make two machines equal
    (docs/results.md: 334 and 225 diffusion-policy steps at the same 10 reference minutes)."""
    groups: dict[tuple[str, int], list[TrainingRun]] = defaultdict(list)
    for run in runs:
        groups[run.split.name, run.seed].append(run)
    here: Machine = (_machine_key(speed), machine)
    redo = set()
    for group in groups.values():
        machines = {run.name: _machine(committed[1], _run_key(run)) if is_complete(layout, run, *committed)
                    else "incomplete" for run in group}
        found = list(machines.values())
        if "incomplete" in found or None in found or not _one_machine(found):  # to do, or several machines
            redo |= {name for name, m in machines.items() if m != "incomplete" and m != here}
    return redo


def seeds_across_machines(training: Iterable[dict], split: str) -> dict[int, list[Machine]]:
    """{training seed: its machines} of the seeds of `split` whose runs were trained on more than one
    machine: their comparison is left out of the tables (`redone_on_this_machine`)."""
    machines: dict[int, set[Machine]] = defaultdict(set)
    for row in training:
        if row["split"] == split and row.get("cpu_speed"):
            machines[int(row["seed"])].add(_machine_of(row))
    return {seed: sorted(found, key=lambda m: (m[0], m[1] or "")) for seed, found in sorted(machines.items())
            if not _one_machine(found)}


def read_results(results_dir: Path) -> tuple[list[dict], list[dict], list[dict]]:
    """(episode rows, training rows, offline rows) committed in `results_dir` (none where it holds no CSV)."""
    paths = [Path(results_dir) / name for name in ("episodes.csv", "training.csv", "offline.csv")]
    return tuple(read_csv(p) if p.exists() else [] for p in paths)  # type: ignore[return-value]


def episode_index(row: dict, first_seed: int) -> int:
    """A paired episode's place in its evaluation: its seed's offset from the evaluation's first seed (an
    evaluation resumed after a cut numbers its own episodes from 0 again)."""
    return row["seed"] - first_seed if row.get("seed") is not None else row["episode"]


def gather(layout: Any, runs: Iterable[TrainingRun], committed: Sequence[Sequence[dict]] = ((), (), ()),
           redone: Collection[str] = (), machine: str | None = None) -> tuple[list[dict], list[dict]]:
    """(episode rows, training rows) of every run: a run complete in the `committed` rows (an earlier
    machine's, read back from the results folder) keeps them, unless it is among the `redone` runs' names;
    any other run gives the completed evaluations and checkpoints found under the layout's folders (an
    incomplete or redone committed run is being trained again there), its training rows named by this
    machine's id `machine`."""
    episodes, training = [], []
    for run in runs:
        if run.name not in redone and is_complete(layout, run, *committed):
            episodes += [r for r in committed[0] if _run_of(r) == _run_key(run)]
            training += [r for r in committed[1] if _run_of(r) == _run_key(run)]
            continue
        key = {"split": run.split.name, "method": run.method, "config": run.config, "seed": run.seed}
        for row in read_ledger(layout.train_dir(run)):
            if not row.cpu_speed:  # a machine whose speed is unknown: the run is redone, its rows do not count
                continue
            checkpoint = asdict(row)
            checkpoint.pop("checkpoint")
            training.append({**key, **checkpoint, MACHINE_FIELD: machine})
            for task in run.split.tasks:
                log = layout.eval_dir(run, row.mark_minutes, task) / "episodes.jsonl"
                if not (log.parent / "eval_info.json").exists() or not log.exists() or not of_checkpoint(log.parent, row):
                    continue  # running, cut off, or of a checkpoint the run no longer has
                for ep in read_episodes(log):
                    if not ep["ended"] or not run.split.on_its_frames(ep, run.frames(layout.budget)):
                        continue  # cut off, or on other frames than the demos' (size, scene): being redone
                    episodes.append({**key, "mark_minutes": row.mark_minutes, "step": row.step, "cpu_s": row.cpu_s,
                                     "cpu_speed": row.cpu_speed,
                                     "task": ep["task"], "episode": episode_index(ep, run.split.eval_seed),
                                     "success": int(ep["success"]),
                                     "steps": ep["steps"], "return": ep["return"],
                                     "initial_state": json.dumps(ep["initial_state"]),
                                     "image_size": ep.get("image_size"), "scene": ep.get("scene") or "default"})
    return episodes, training


def gather_offline(layout: Any, runs: Iterable[TrainingRun], committed: Sequence[Sequence[dict]] = ((), (), ()),
                   redone: Collection[str] = ()) -> list[dict]:
    """Offline rows of every run that has them: a run complete in the `committed` rows (episodes, training,
    offline) and not `redone` keeps its committed offline rows; any other gives the figures found under the
    layout's folders."""
    rows = []
    for run in runs:
        if not run.offline:
            continue
        if run.name not in redone and is_complete(layout, run, *committed):
            rows += [r for r in committed[2] if _run_of(r) == _run_key(run)]
            continue
        for checkpoint in read_ledger(layout.train_dir(run)):
            path = layout.offline_path(run, checkpoint.mark_minutes)
            if not checkpoint.cpu_speed or not path.exists():
                continue
            figures = json.loads(path.read_text())
            row = {"split": run.split.name, "method": run.method, "config": run.config, "seed": run.seed,
                   "mark_minutes": checkpoint.mark_minutes, "step": checkpoint.step, "cpu_s": checkpoint.cpu_s}
            for name in OFFLINE_FIGURES:
                value = figures.get(name)
                row[name] = "/".join(f"{v:.4f}" for v in value) if isinstance(value, list) else \
                    ("" if value is None else f"{value:.4f}")
            rows.append(row)
    return rows


def write_csv(path: Path, fields: Sequence[str], rows: Iterable[dict]) -> Path:
    with replacing(path) as tmp, tmp.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(fields))
        writer.writeheader()
        writer.writerows(rows)
    return path


def read_csv(path: Path) -> list[dict]:
    with Path(path).open(newline="") as f:
        rows = list(csv.DictReader(f))
    for row in rows:
        for key in ("seed", "step", "episode", "success", "steps"):
            if key in row:
                row[key] = int(row[key])
        for key in ("mark_minutes", "cpu_s", "return", "wall_s", "data_s", "update_s"):
            if key in row:
                row[key] = float(row[key])
        if "image_size" in row:
            row["image_size"] = int(row["image_size"]) if row["image_size"] else None
        for key in ("cpu_speed", *LOAD_FIELDS):  # empty: not measured
            if key in row:
                row[key] = float(row[key]) if row[key] else None
    return rows


def pairing_mismatches(episodes: Iterable[dict]) -> list[str]:
    """Episodes (lerobot-eval seed, task, episode) whose initial state differs between the runs that
    evaluated them, across splits that share an evaluation seed (the few-demo runs face the held-out
    split's episodes); [] means every method and checkpoint faced the same episodes."""
    first_seed = {name: split.eval_seed for name, split in _SPLITS.items()}
    states: dict[tuple, dict[str, list[str]]] = defaultdict(lambda: defaultdict(list))
    for row in episodes:
        who = f"{row['config']}/seed{row['seed']}@{row['mark_minutes']:g}"
        states[(first_seed[row["split"]], row["task"], row["episode"])][row["initial_state"]].append(who)
    return [f"seed {seed} {task} episode {ep}: {len(found)} different initial states ("
            + "; ".join(f"{', '.join(w[:3])}{'...' if len(w) > 3 else ''}" for w in found.values()) + ")"
            for (seed, task, ep), found in sorted(states.items()) if len(found) > 1]


def success_by_seed(episodes: Iterable[dict]) -> dict[tuple, dict[str, dict[int, float]]]:
    """{(split, config, mark): {task: {seed: success rate}}}."""
    hits: dict[tuple, dict[str, dict[int, list[int]]]] = defaultdict(lambda: defaultdict(lambda: defaultdict(list)))
    for row in episodes:
        hits[(row["split"], row["config"], row["mark_minutes"])][row["task"]][row["seed"]].append(row["success"])
    return {key: {task: {seed: sum(v) / len(v) for seed, v in seeds.items()} for task, seeds in tasks.items()}
            for key, tasks in hits.items()}


def overall_by_seed(per_task: dict[str, dict[int, float]]) -> dict[int, float]:
    """{seed: mean success over the tasks} for the seeds that have every task."""
    seeds = set.intersection(*(set(s) for s in per_task.values())) if per_task else set()
    return {seed: statistics.mean(per_task[t][seed] for t in per_task) for seed in sorted(seeds)}


def winners(episodes: Sequence[dict], budget: Budget, tasks: Sequence[str]) -> dict[str, dict[str, Any]]:
    """Each method's tuning configuration with the highest mean success over the tuning tasks and the
    tuning seeds at the sweep's evaluated CPU mark (ties: the first in the sweep's order, the method's usual
    setting first). A method whose configurations are not all evaluated on every tuning task with every
    tuning seed has no winner yet."""
    table, mark = success_by_seed(episodes), budget.tuning_eval_minutes
    out = {}
    for method, configs in sweeps(budget).items():
        scores = {}
        for config in configs:
            per_task = table.get(("tuning", config, mark), {})
            seeds = overall_by_seed(per_task) if set(per_task) == set(tasks) else {}
            if set(seeds) >= set(TUNING.train_seeds):
                scores[config] = statistics.mean(seeds[s] for s in TUNING.train_seeds)
        if len(scores) == len(configs):
            best = max(configs, key=lambda c: (scores[c], -list(configs).index(c)))
            out[method] = {"config": best, "cpu_minutes": mark, "success": scores}
    return out


def _fmt(values: Sequence[float]) -> str:
    """'mean (min-max)' of per-seed success rates in percent; one seed: its value."""
    if len(values) == 1:
        return f"{100 * values[0]:.0f}%"
    return f"{100 * statistics.mean(values):.0f}% ({100 * min(values):.0f}-{100 * max(values):.0f})"


def tuning_markdown(episodes: Sequence[dict], budget: Budget, tasks: Sequence[str]) -> str:
    table = success_by_seed(episodes)
    lines = ["| method | configuration | CPU-min | " + " | ".join(tasks) + " | all |",
             "|---|---|---:|" + "---:|" * (len(tasks) + 1)]
    for method, configs in sweeps(budget).items():
        for config in configs:
            for mark in (budget.tuning_eval_minutes,):
                per_task = table.get(("tuning", config, mark))
                if not per_task:
                    continue
                cells = [_fmt(list(per_task[t].values())) if t in per_task else "-" for t in tasks]
                overall = overall_by_seed(per_task) if set(per_task) == set(tasks) else {}
                lines.append(f"| {method} | {config} | {mark:g} | " + " | ".join(cells)
                             + f" | {_fmt(list(overall.values())) if overall else '-'} |")
    return "\n".join(lines) + "\n"


def success_markdown(episodes: Sequence[dict], split: str, runs: Sequence[tuple[str, str | None]],
                     marks: Sequence[float], tasks: Sequence[str], label: str = "configuration") -> str:
    """Per (method, configuration) of `split` and CPU mark: success per task and over all tasks, the mean
    over the training seeds evaluated on every task, with the range, and those seeds counted."""
    table = success_by_seed(episodes)
    lines = [f"| method | {label} | CPU-min | seeds | " + " | ".join(tasks) + " | all |",
             "|---|---|---:|---:|" + "---:|" * (len(tasks) + 1)]
    for method, config in runs:
        for mark in marks:
            per_task = table.get((split, config, mark))
            if not per_task:
                continue
            overall = overall_by_seed(per_task) if set(per_task) == set(tasks) else {}
            if not overall:
                continue  # no training seed evaluated on every task yet
            cells = [_fmt([per_task[t][seed] for seed in overall]) for t in tasks]  # the same seeds as "all"
            lines.append(f"| {method} | {config} | {mark:g} | {len(overall)} | " + " | ".join(cells)
                         + f" | {_fmt(list(overall.values()))} |")
    return "\n".join(lines) + "\n"


def reported_runs(winning: dict[str, str]) -> list[tuple[str, str | None]]:
    """(method, configuration) of the held-out tables: each method's winner, then PAD's winner without
    its image half (`pose_only`) once PAD has one."""
    runs = [(m, winning.get(m)) for m in METHODS]
    if "pad" in winning:
        runs.append(("pad", pose_only_name(winning["pad"], Budget())))
    return runs


def compared_pairs(winning: dict[str, str]) -> list[tuple[str, str]]:
    """(run, against) of the held-out paired differences: PAD's winner against each baseline's and against
    itself without its image half, and that ablation against each baseline's."""
    if "pad" not in winning:
        return []
    pad, ablation = winning["pad"], pose_only_name(winning["pad"], Budget())
    baselines = [winning[m] for m in METHODS if m != "pad" and m in winning]
    return [*((pad, b) for b in baselines), (pad, ablation), *((ablation, b) for b in baselines)]


def heldout_markdown(episodes: Sequence[dict], winning: dict[str, str], marks: Sequence[float],
                     tasks: Sequence[str]) -> str:
    """Per method (its winning configuration, and PAD's without its image half) and CPU mark, on the
    held-out split (`success_markdown`)."""
    return success_markdown(episodes, "heldout", reported_runs(winning), marks, tasks)


def few_demo_markdown(episodes: Sequence[dict], offline: Sequence[dict], configs: Sequence[tuple[str, str]],
                      marks: Sequence[float], tasks: Sequence[str], split: str) -> str:
    """The few-demo experiment's tables: env success per (method, configuration) at each evaluated mark
    (mean over training seeds, range in brackets), then its offline figures at every mark (means over
    the seeds; ratios to the model-free baselines, below 1 beats them)."""
    lines = [success_markdown(episodes, split, configs, marks, tasks, label="run")]
    lines += ["", "| method | run | CPU-min | seeds | steps | first action / mean | chunk / mean | frames k=1..K / copy "
              "| forward dynamics / copy | inverse dynamics first action / mean |", "|---|---|---:|---:|---:|---:|---:|---|---|---:|"]
    groups: dict[tuple, list[dict]] = defaultdict(list)
    for row in offline:
        if row["split"] == split:
            groups[(row["config"], float(row["mark_minutes"]))].append(row)

    def mean_of(rows: list[dict], name: str) -> str:
        values = [[float(v) for v in str(r[name]).split("/")] for r in rows if r.get(name) not in (None, "")]
        if not values:
            return "-"
        return " / ".join(f"{statistics.mean(column):.2f}" for column in zip(*values, strict=True))

    for method, config in configs:
        for (name, mark), rows in sorted(groups.items(), key=lambda kv: kv[0][1]):
            if name == config:
                steps = statistics.mean(int(r["step"]) for r in rows)
                lines.append(f"| {method} | {config} | {mark:g} | {len(rows)} | {steps:.0f} | "
                             + " | ".join(mean_of(rows, f) for f in OFFLINE_FIGURES) + " |")
    return "\n".join(lines) + "\n"


def training_markdown(training: Sequence[dict]) -> str:
    """Steps reached, steps per (reference) CPU-second and seconds per step at each CPU mark, per
    configuration and machine (mean over seeds), and the cores other processes kept busy and the hypervisor took meanwhile (mean over the runs that measured
    it, with their number where not every run did; "-": none did)."""
    groups: dict[tuple, list[dict]] = defaultdict(list)
    for row in training:
        machine = row.get(MACHINE_FIELD) or f"{float(row.get('cpu_speed') or 0):g}"
        groups[(row["split"], row["method"], row["config"], row["mark_minutes"], machine)].append(row)
    lines = ["| split | method | configuration | CPU-min | machine | runs | steps | steps / CPU-s | wall min "
             "| data_s / step | update_s / step | other cores busy | cores stolen |",
             "|---|---|---|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|"]

    def load(rows: list[dict], name: str) -> str:
        measured = [r[name] for r in rows if r.get(name) is not None]
        if not measured:
            return "-"
        mean = f"{statistics.mean(measured):.2f}"
        return mean if len(measured) == len(rows) else f"{mean} ({len(measured)} of {len(rows)} runs)"

    for (split, method, config, mark, machine), rows in sorted(groups.items(), key=lambda kv: (
            kv[0][0], METHODS.index(kv[0][1]), kv[0][2], kv[0][3], kv[0][4])):
        mean = {k: statistics.mean(r[k] for r in rows) for k in ("step", "wall_s", "data_s", "update_s", "cpu_s")}
        rate = mean["step"] / mean["cpu_s"] if mean["cpu_s"] else 0.0  # per reference CPU-second
        lines.append(f"| {split} | {method} | {config} | {mark:g} | {machine} | {len(rows)} | {mean['step']:.0f} | "
                     f"{rate:.3f} | {mean['wall_s'] / 60:.1f} | {mean['data_s']:.3f} | {mean['update_s']:.3f} | "
                     f"{load(rows, 'other_cores')} | {load(rows, 'stolen_cores')} |")
    return "\n".join(lines) + "\n"


def learning_curve(episodes: Sequence[dict], winning: dict[str, str], marks: Sequence[float],
                   tasks: Sequence[str], path: Path) -> Path | None:
    """Held-out success over all tasks against CPU minutes, per method: the mean over seeds with the
    range shaded, and the number of seeds in the label. None when no method has a complete mark."""
    try:
        import matplotlib
    except ModuleNotFoundError as error:
        raise ModuleNotFoundError("The learning curve needs matplotlib: pip install 'lerobot_policy_pad[viz]'.") from error
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    table = success_by_seed(episodes)
    fig, ax = plt.subplots(figsize=(5.5, 3.6))
    drawn = False
    for method, config in reported_runs(winning):
        points = []
        for mark in marks:
            per_task = table.get(("heldout", config, mark), {})
            overall = list(overall_by_seed(per_task).values()) if set(per_task) == set(tasks) else []
            if overall:
                points.append((mark, statistics.mean(overall), min(overall), max(overall), len(overall)))
        if points:
            xs, mean, low, high, seeds = zip(*points, strict=True)
            counts = f"{min(seeds)}" if min(seeds) == max(seeds) else f"{min(seeds)}-{max(seeds)}"
            ax.plot(xs, [100 * m for m in mean], marker="o",
                    label=f"{method} ({config}; {counts} seed{'s' if max(seeds) > 1 else ''})")
            ax.fill_between(xs, [100 * v for v in low], [100 * v for v in high], alpha=0.2)
            drawn = True
    if not drawn:
        plt.close(fig)
        return None
    ax.set(xlabel="training CPU minutes (reference machine)", ylabel="success, held-out tasks (%)",
           ylim=(-2, 102), xticks=list(marks))
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    with replacing(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=120)
    plt.close(fig)
    return path


def _differences_section(episodes: Sequence[dict], split: str, pairs: Sequence[tuple[str, str]],
                         marks: Sequence[float], tasks: Sequence[str]) -> list[str]:
    """The lines of results.md that give the paired differences of `pairs` (`differences_markdown`), with
    what they resample; none while no pair has a complete seed."""
    table = differences_markdown(episodes, split, pairs, marks, tasks)
    if not table:
        return []
    held = significant_differences(episodes, split, pairs, marks, tasks)
    claims = ["Differences that hold at p < 0.05 by the seed-level permutation test: "
              + ("; ".join(held) if held else "none") + ".", ""]
    return [*claims, "Each run's success minus another's on the episodes both faced (the same initial states), in "
            "percentage points. The bootstrap resamples the episodes within each task, drawn once for both runs, "
            "and each run's training seeds, drawn apart: with one seed per run it holds the episodes' variation "
            "alone, and with few seeds it understates the seeds'. Welch's interval is on the training seeds' "
            "success rates alone (two seeds or more per run).", "", table]


def significant_differences(episodes: Sequence[dict], split: str, pairs: Sequence[tuple[str, str]],
                            marks: Sequence[float], tasks: Sequence[str], alpha: float = 0.05) -> list[str]:
    """'a over b by D points at M CPU-min (p = P)' for each pair and mark whose seed-level permutation
    test gives p < `alpha`; the README states these and nothing more."""
    held = []
    for a, b in pairs:
        for mark in marks:
            found = paired_difference(episodes, split, a, b, mark, tasks)
            if found and found.p_permutation < alpha:
                lead, trail = (a, b) if found.difference > 0 else (b, a)
                held.append(f"{lead} over {trail} by {abs(100 * found.difference):.1f} points at {mark:g} CPU-min "
                            f"(p = {found.p_permutation:.3f}, {found.seeds_a} and {found.seeds_b} seeds)")
    return held


def write_results(results_dir: Path, episodes: Sequence[dict], training: Sequence[dict], budget: Budget,
                  tuning_tasks: Sequence[str], heldout_tasks: Sequence[str],
                  winning: dict[str, str] | None = None, offline: Sequence[dict] = ()) -> list[Path]:
    """Writes episodes.csv, training.csv, offline.csv (when there are offline rows), winners.json (when the
    sweep is complete), results.md and curve.png (removed while no method has a complete held-out mark) into
    `results_dir` from the rows; returns what it wrote."""
    results_dir.mkdir(parents=True, exist_ok=True)
    # the load columns only once a row measured them: a training.csv without them is what code before them
    # writes and rewrites (a benchmark still running an older commit)
    extra = tuple(f for f in (*LOAD_FIELDS, MACHINE_FIELD) if any(r.get(f) not in (None, "") for r in training))
    unmeasured = [f for f in (*LOAD_FIELDS, MACHINE_FIELD) if f not in extra]
    written = [write_csv(results_dir / "episodes.csv", EPISODE_FIELDS, episodes),
               write_csv(results_dir / "training.csv", TRAINING_FIELDS + extra,
                         [{k: v for k, v in r.items() if k not in unmeasured} for r in training])]
    if offline:
        written.append(write_csv(results_dir / "offline.csv", OFFLINE_FIELDS, offline))
    tuning = [r for r in episodes if r["split"] == "tuning"]
    chosen = winners(tuning, budget, tuning_tasks)
    if chosen:
        written.append(write_text(results_dir / "winners.json", json.dumps(chosen, indent=2) + "\n"))
    winning = winning or {m: w["config"] for m, w in chosen.items()}
    across = {split: seeds_across_machines(training, split) for split in (HELDOUT.name, few_demo.FEW_DEMO.name)}

    def one_machine(row: dict) -> bool:
        return int(row["seed"]) not in across.get(row["split"], {})

    compared = [r for r in episodes if one_machine(r)
                and _SPLITS[r["split"]].on_its_frames(r, frame_side(r["config"], budget))]  # the run's frames only
    left_out = "; ".join(f"{split} seed {seed} (machines by CPU speed and id: "
                         + ", ".join(f"{speed:g}" + (f" #{name}" if name else "") for speed, name in machines) + ")"
                         for split, seeds in across.items() for seed, machines in seeds.items())
    on_machines = ("Each training seed's runs were trained on one machine." if not left_out else
                   f"Left out of the tables below, trained on more than one machine: {left_out}.")
    mismatches = pairing_mismatches(episodes)
    pairing = (f"Paired: every evaluated episode's initial state is the same across all runs and checkpoints "
               f"that evaluated it ({len({(r['split'], r['task'], r['episode']) for r in episodes})} episodes)."
               if not mismatches else "NOT paired:\n\n" + "\n".join(f"- {m}" for m in mismatches))
    text = ["# Fair comparison: tables built from episodes.csv and training.csv", "",
            "Built by `lerobot-pad-benchmark --stages table`; the protocol is in docs/results.md.", "", pairing, "",
            on_machines, "",
            "## Tuning sweep (tuning tasks, tuning seeds)", "", tuning_markdown(tuning, budget, tuning_tasks),
            "Winners: " + (", ".join(f"{m}: {c}" for m, c in winning.items()) or "not yet (sweep incomplete)"), "",
            "## Held-out tasks and seeds (mean over training seeds, range in brackets)", "",
            heldout_markdown(compared, winning, budget.cpu_minutes, heldout_tasks),
            *_differences_section(compared, HELDOUT.name, compared_pairs(winning), budget.cpu_minutes, heldout_tasks),
            "## Training: steps and seconds per step at each CPU mark", "", training_markdown(training)]
    if any(r["split"] == few_demo.FEW_DEMO.name for r in [*episodes, *training]):
        text[-3:-3] = [f"## Few demos plus action-free video ({few_demo.ROBOT_DEMOS_PER_TASK} robot demos per "
                       "held-out task; the protocol is in docs/results.md)", "",
                       few_demo_markdown(compared, [r for r in offline if one_machine(r)], few_demo.REPORTED,
                                         few_demo.ENV_EVAL_MARKS,
                                         few_demo.FEW_DEMO.tasks, few_demo.FEW_DEMO.name),
                       *_differences_section(compared, few_demo.FEW_DEMO.name, few_demo.DIFFERENCES,
                                             few_demo.ENV_EVAL_MARKS, few_demo.FEW_DEMO.tasks)]
    written.append(write_text(results_dir / "results.md", "\n".join(text)))
    curve = learning_curve(compared, winning, budget.cpu_minutes, heldout_tasks, results_dir / "curve.png")
    if curve:
        written.append(curve)
    else:  # built from the rows alone: an older curve of rows that no longer count goes
        (results_dir / "curve.png").unlink(missing_ok=True)
    return written
