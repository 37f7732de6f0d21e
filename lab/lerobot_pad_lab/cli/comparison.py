"""lerobot-pad-benchmark: the fair comparison of PAD, LeRobot's diffusion policy and ACT on Meta-World
(lerobot_pad_lab.protocol). Stages, each resumable (rerun the same command after a cut):

    collect  expert demos of the tuning and the held-out tasks (one split per core)
    tune     every configuration of every method on the tuning tasks: train to each tuning CPU mark,
             evaluate each mark's checkpoint on the tuning tasks with the tuning seed
    heldout  each method's winner (from the tuning rows, or --winners) on the held-out tasks, every
             training seed, evaluated at every CPU mark with the held-out seed
    fewdemo  the few-demo experiment (lerobot_pad_lab.few_demo): the winners on 3 robot demos per
             held-out task, PAD also with action-free video (co-trained, or pretrained then adapted);
             lerobot-eval success and the offline figures (lerobot-pad-evaluate-dataset) of each checkpoint
    table    gather the raw rows into --results_dir (episodes.csv, training.csv, offline.csv), build winners.json,
             results.md and curve.png from them

    lerobot-pad-benchmark                         # all stages: many CPU hours (docs/results.md)
    lerobot-pad-benchmark --stages tune,table     # the sweep only
    lerobot-pad-benchmark --stages table          # tables from what has finished so far
    lerobot-pad-benchmark --stages fewdemo,table --seeds 3   # one training seed: it ends after that seed

Jobs run seed by seed (a seed's trainings first, then its evaluations), one per core, pinned to it
(OMP_NUM_THREADS=1), so each run's CPU seconds are its own. Training CPU seconds are counted in the
reference machine's seconds (--cpu_speed, measured at the start), so that runs made on different machines
got the same compute; the rows in --results_dir carry the work from one machine to the next (a run
complete there is not run again). That calibration does not make two machines equal, so the
runs of one training seed are compared on one machine: a complete run whose seed has runs still to do, or
runs made on another machine, is trained again with them (and the tables leave out a seed that spans
machines). A machine is named by its CPU speed and a random id kept in <output_dir>/machine.json.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import uuid
from pathlib import Path

from lerobot_pad_lab import few_demo
from lerobot_pad_lab.jobs import (
    BenchmarkError,
    Job,
    Layout,
    collect_job,
    eval_jobs,
    mix_job,
    offline_jobs,
    run_jobs,
    train_job,
    trainings_first,
    with_their_data,
)
from lerobot_pad_lab.processes import sigterm_as_interrupt
from lerobot_pad_lab.protocol import (
    FRAME_SIDES,
    HELDOUT,
    METHODS,
    TUNING,
    Budget,
    Split,
    heldout_runs,
    sweeps,
    tuning_runs,
)
from lerobot_pad_lab.recipe import CONFIGS_DIR
from lerobot_pad_lab.results import (
    gather,
    gather_offline,
    is_complete,
    read_results,
    redone_on_this_machine,
    stamp_trained_here,
    write_results,
)

STAGES = ("collect", "tune", "heldout", "fewdemo", "table")


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="lerobot-pad-benchmark", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--stages", default=",".join(STAGES), help=f"comma-separated, among {','.join(STAGES)}")
    p.add_argument("--output_dir", type=Path, default=Path("outputs/fair"),
                   help="demos, training runs, evaluations and logs")
    p.add_argument("--results_dir", type=Path, default=Path("docs/results/comparison"),
                   help="the raw rows, tables and curve (small: meant to be committed)")
    p.add_argument("--winners", default=None, metavar="METHOD=CONFIG,...",
                   help="held-out configurations instead of the tuning sweep's winners (then say so when "
                   "you report them)")
    p.add_argument("--seeds", default=None, metavar="SEED,...",
                   help=f"the training seeds of the heldout and fewdemo stages to run, among "
                   f"{','.join(map(str, HELDOUT.train_seeds))} (default: all); the tables keep every seed's rows")
    p.add_argument("--cores", default=None,
                   help="comma-separated CPU cores, one job on each (default: every core this process may use)")
    p.add_argument("--cpu_speed", type=float, default=None,
                   help="this machine's CPU seconds per reference second (default: measured, kept in "
                   "<output_dir>/machine.json; see lerobot_pad_lab.cpu_speed)")
    p.add_argument("--configs_dir", type=Path, default=CONFIGS_DIR)
    p.add_argument("--bin_dir", type=Path, default=Path(sys.executable).parent,
                   help="where lerobot-pad-train, lerobot-pad-eval, lerobot-pad-collect-metaworld, "
                   "lerobot-pad-mix-datasets and lerobot-pad-evaluate-dataset are")
    return p


def parse_seeds(text: str | None) -> set[int] | None:
    """The training seeds `--seeds` names (None: every seed of the held-out split)."""
    if text is None:
        return None
    try:
        seeds = {int(s) for s in text.split(",") if s.strip()}
    except ValueError:
        raise ValueError(f"--seeds takes comma-separated integers, e.g. --seeds 1,3; got {text!r}") from None
    known = ",".join(map(str, HELDOUT.train_seeds))
    if not seeds:
        raise ValueError(f"--seeds names no seed; name some of the training seeds {known}, e.g. --seeds 3")
    if unknown := seeds - set(HELDOUT.train_seeds):
        raise ValueError(f"--seeds: {sorted(unknown)} not among the training seeds {known}, e.g. --seeds 3")
    return seeds


def parse_winners(text: str | None, budget: Budget) -> dict[str, str] | None:
    if text is None:
        return None
    table, out = sweeps(budget), {}
    for item in filter(None, text.split(",")):
        method, _, config = item.partition("=")
        if method not in table or config not in table[method]:
            raise ValueError(f"--winners {item!r}: expected METHOD=CONFIG with a configuration of that method's "
                             f"sweep: {json.dumps({m: list(c) for m, c in table.items()})}")
        out[method] = config
    if set(out) != set(METHODS):
        raise ValueError(f"--winners needs one configuration for each of {', '.join(METHODS)}")
    return out


def _machine_file(output_dir: Path) -> tuple[Path, dict]:
    """<output_dir>/machine.json and what it holds ({} where there is none yet)."""
    path = output_dir / "machine.json"
    return path, json.loads(path.read_text()) if path.exists() else {}


def machine_speed(output_dir: Path, given: float | None) -> float:
    """This machine's CPU speed against the reference: `given`, or the one measured before into
    `output_dir`/machine.json on the same processor, or measured now (2-5 rounds of about 7 s) and kept there (with the
    machine's id, `machine_id`, unless the file was another processor's)."""
    from lerobot_pad.atomic import write_text
    from lerobot_pad_lab.cpu_speed import WORKLOAD_VERSION, cpu_name, measure_speed

    if given is not None:
        if not given > 0:
            raise SystemExit(f"--cpu_speed must be > 0, got {given}")
        return given
    path, known = _machine_file(output_dir)
    if known.get("cpu") == cpu_name() and known.get("workload_version") == WORKLOAD_VERSION:
        return float(known["cpu_speed"])
    print("measuring this machine's CPU speed (lerobot_pad_lab.cpu_speed) ...", flush=True)
    measured = measure_speed()
    if known.get("machine_id") and known.get("cpu", measured["cpu"]) == measured["cpu"]:  # not another processor's
        measured["machine_id"] = known["machine_id"]
    output_dir.mkdir(parents=True, exist_ok=True)
    write_text(path, json.dumps(measured, indent=2) + "\n")
    print(f"CPU speed {measured['cpu_speed']:g} ({measured['cpu']}): a reference CPU-minute is "
          f"{measured['cpu_speed']:g} of this machine's", flush=True)
    return float(measured["cpu_speed"])


def machine_id(output_dir: Path, create: bool = True) -> str | None:
    """The name of the machine that trains in `output_dir`: a random id kept in its machine.json, made the
    first time (when `create`; else None where there is none yet). Training rows gathered from this folder
    carry it, so that two machines of the same measured CPU speed are told apart (a fresh machine starts
    with an empty folder, so a new id). Code before ids cannot rewrite a training.csv that holds them."""
    from lerobot_pad.atomic import write_text

    path, known = _machine_file(output_dir)
    if not known.get("machine_id") and create:
        known["machine_id"] = uuid.uuid4().hex[:12]
        output_dir.mkdir(parents=True, exist_ok=True)
        write_text(path, json.dumps(known, indent=2) + "\n")
    return known.get("machine_id") or None


def few_demo_data(layout: Layout) -> list:
    """The few-demo experiment's datasets beside the held-out demos: the tuning demos in its scene, its
    robot demos, its test demos, the mixture."""
    tuning_video = collect_job(layout, TUNING, few_demo.TUNING_VIDEO, scene=few_demo.FEW_DEMO.scene)
    return [tuning_video,
            collect_job(layout, few_demo.FEW_DEMO, few_demo.ROBOT, few_demo.ROBOT_DEMOS_PER_TASK, HELDOUT.demo_seed),
            collect_job(layout, few_demo.FEW_DEMO, few_demo.TEST, few_demo.TEST_DEMOS_PER_TASK, few_demo.TEST_SEED),
            mix_job(layout, few_demo.MIXTURE, few_demo.mix_command(layout.script("lerobot-pad-mix-datasets"),
                                                                   layout.data_root),
                    after=(tuning_video.name, f"data/{HELDOUT.name}", f"data/{few_demo.ROBOT}"), scene=few_demo.FEW_DEMO.scene)]


def main(argv: list[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    stages = [s for s in args.stages.split(",") if s]
    if unknown := [s for s in stages if s not in STAGES]:
        parser.error(f"--stages: unknown {unknown}; choose among {','.join(STAGES)}")
    budget = Budget()
    try:
        forced = parse_winners(args.winners, budget)
        seeds = parse_seeds(args.seeds)
    except ValueError as err:
        parser.error(str(err))

    def demos(split: Split) -> list[Job]:
        """The split's demos at every side a configuration reads (with_their_data keeps those a run needs)."""
        return [collect_job(layout, split, side=side) for side in FRAME_SIDES]

    def selected(runs: list) -> list:
        """The runs of the seeds `--seeds` names."""
        return runs if seeds is None else [run for run in runs if run.seed in seeds]

    cores = [int(c) for c in args.cores.split(",")] if args.cores else sorted(os.sched_getaffinity(0))
    trains = bool({"tune", "heldout", "fewdemo"} & set(stages))
    speed = machine_speed(args.output_dir, args.cpu_speed) if trains else 1.0
    machine = machine_id(args.output_dir, create=trains or (args.output_dir / "machine.json").exists())
    layout = Layout(args.output_dir, args.configs_dir, args.bin_dir, budget, speed)
    previous = signal.signal(signal.SIGTERM, sigterm_as_interrupt)
    failed: list[str] = []

    committed = read_results(args.results_dir)  # what earlier machines finished and committed
    if machine:  # rows from before machine ids, of runs whose checkpoints are here: this machine's
        committed = (committed[0], stamp_trained_here(layout, committed[1], machine), committed[2])
    redone: set[str] = set()  # committed runs trained again here, beside the rest of their seed

    def results(winning: dict[str, str] | None) -> None:
        runs = tuning_runs(budget)
        if winning:
            runs += heldout_runs(winning, budget) + few_demo.few_demo_runs(winning, budget)
        episodes, training = gather(layout, runs, committed, redone, machine)
        offline = gather_offline(layout, runs, committed, redone)
        for path in write_results(args.results_dir, episodes, training, budget, TUNING.tasks, HELDOUT.tasks,
                                  winning, offline):
            print(f"wrote {path}")

    def chosen() -> dict[str, str] | None:
        if forced:
            return forced
        path = args.results_dir / "winners.json"  # a method has a winner once its sweep is complete
        found = {m: w["config"] for m, w in json.loads(path.read_text()).items()} if path.exists() else {}
        return found if set(found) == set(METHODS) else None  # the other stages need every method's

    def needed_winners() -> dict[str, str]:
        if (winning := chosen()) is None:
            raise BenchmarkError(f"no winner of every method in {args.results_dir / 'winners.json'}: run the "
                                 "tune stage to the end first, or name them with --winners")
        return winning

    def jobs_of(runs: list, offline_folder: str | None = None, seed_by_seed: bool = True) -> list:
        """Each run's training and evaluations (and offline figures on the demos in `offline_folder`), but
        for runs whose rows are complete in the results folder; with `seed_by_seed` (the compared seeds) a
        seed's trainings before its other jobs, else each run's evaluations right after its training (the
        sweep: a run's rows are complete, and carried to the next machine, as soon as it is evaluated,
        instead of after every training of its seed); a run that starts from another's checkpoint brings
        that run's training along (done already where its checkpoint is on this machine)."""
        seeded: list[tuple[int, Job]] = []
        for run in runs:
            if run.name in redone:
                print(f"trained again on this machine, with the rest of its seed: {run.name}", flush=True)
            elif is_complete(layout, run, *committed):
                print(f"done already (rows in {args.results_dir}): {run.name}", flush=True)
                continue
            jobs = [train_job(layout, run.start)] if run.start is not None else []
            jobs += [train_job(layout, run), *eval_jobs(layout, run)]
            jobs += offline_jobs(layout, run, offline_folder) if offline_folder and run.offline else []
            names = {job.name for _, job in seeded}
            seeded += [(run.seed, job) for job in jobs if job.name not in names]
        return trainings_first(seeded) if seed_by_seed else [job for _, job in seeded]

    try:
        if "collect" in stages:
            codes = run_jobs([*demos(TUNING), *demos(HELDOUT)], cores)
            failed += [n for n, c in codes.items() if c]
        if "tune" in stages:
            jobs = with_their_data(demos(TUNING), jobs_of(tuning_runs(budget), seed_by_seed=False))
            codes = run_jobs(jobs, cores, finished=lambda name, ok: results(chosen()))
            failed += [n for n, c in codes.items() if c]
            results(chosen())
        if {"heldout", "fewdemo"} & set(stages):  # one list: a core the held-out runs leave free takes a few-demo job
            winning = needed_winners()
            heldout, fewdemo = selected(heldout_runs(winning, budget)), selected(few_demo.few_demo_runs(winning, budget))
            compared = (heldout if "heldout" in stages else []) + (fewdemo if "fewdemo" in stages else [])
            redone |= redone_on_this_machine(layout, compared, committed, speed, machine)
            jobs = jobs_of(heldout) if "heldout" in stages else []
            if "fewdemo" in stages:
                jobs += with_their_data(few_demo_data(layout), jobs_of(fewdemo, few_demo.TEST))
            jobs = with_their_data(demos(HELDOUT), jobs)  # the demos both stages train on
            codes = run_jobs(jobs, cores, finished=lambda name, ok: results(winning))
            failed += [n for n, c in codes.items() if c]
        if {"table", "heldout", "fewdemo"} & set(stages):
            results(chosen())
    except BenchmarkError as err:
        print(f"lerobot-pad-benchmark: {err}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("\nlerobot-pad-benchmark: interrupted; every job was stopped (rerun to resume)", file=sys.stderr)
        return 130
    finally:
        signal.signal(signal.SIGTERM, previous)
    if failed:
        print(f"failed: {', '.join(dict.fromkeys(failed))} (see {args.output_dir / 'logs'}); rerun to retry them", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
