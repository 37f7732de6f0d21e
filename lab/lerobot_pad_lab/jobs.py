"""The fair comparison (lerobot_pad_lab.protocol) as jobs on pinned cores: collect each split's
demos, train every run with lerobot-pad-train (checkpoints at CPU-time marks), evaluate every mark's
checkpoint with lerobot-pad-eval on each task of the run's split (one lerobot-eval call per task, so a
task's episodes start from the split's seed whatever else runs), and gather the rows.

Every job is resumable: a training run that was cut off resumes from its last checkpoint (its CPU count
continues from that checkpoint's), an evaluation is redone only if its episode log is incomplete or was
made on frames of another size than the demos', offline figures only where their file is missing. The
committed rows carry the work across machines: a run whose rows are complete there is not run again. Each
job runs on one core of its own, one thread (OMP_NUM_THREADS=1), its data workers on the same core."""

from __future__ import annotations

import json
import shlex
import shutil
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from lerobot_pad.atomic import write_text
from lerobot_pad.evaluation.episode_log import read_episodes
from lerobot_pad.metaworld.scene import recorded_scene
from lerobot_pad_lab.cpu_time import CADENCE_FLAGS, CpuCheckpoint, read_ledger, read_resume_point
from lerobot_pad_lab.processes import Child, Launch, child_env, launch_process, stop
from lerobot_pad_lab.protocol import (
    TUNING,
    Budget,
    Split,
    TrainingRun,
    dataset_repo_id,
    latent_cache_dir,
    run_eval_marks,
    run_marks,
    split_folder,
    train_flags,
)


class BenchmarkError(RuntimeError):
    """A problem the user can fix; the message says how."""


@dataclass
class Job:
    """A command to run on one core, skipped when `done()` already holds; `prepare(job)` runs just before
    it starts (and may set its command)."""

    name: str
    cmd: list[str]
    log: Path
    done: Callable[[], bool]
    after: tuple[str, ...] = ()
    prepare: Callable[[Job], None] | None = None


@dataclass
class Layout:
    """Where the benchmark keeps its data, runs and evaluations."""

    output_dir: Path
    configs_dir: Path
    bin_dir: Path
    budget: Budget = field(default_factory=Budget)
    cpu_speed: float = 1.0  # this machine's CPU seconds per reference second (lerobot_pad_lab.cpu_speed)

    @property
    def data_root(self) -> Path:
        return self.output_dir / "data"

    @staticmethod
    def _scene(run: TrainingRun) -> str:
        """The folder of the runs of a split's scene: none for the env's own, so that the runs of another
        scene never take a checkpoint or an evaluation of the default scene's for their own."""
        return "" if run.split.scene == "default" else f"{run.split.scene}_scene"

    def train_dir(self, run: TrainingRun) -> Path:
        return self.output_dir / "train" / self._scene(run) / run.name

    def eval_dir(self, run: TrainingRun, mark: float, task: str) -> Path:
        return self.output_dir / "eval" / self._scene(run) / run.name / f"cpu{mark:g}min" / task

    def offline_path(self, run: TrainingRun, mark: float) -> Path:
        """The offline figures (lerobot-pad-evaluate-dataset --json) of the run's checkpoint at `mark`."""
        return self.output_dir / "eval" / self._scene(run) / run.name / f"cpu{mark:g}min" / "offline.json"

    def script(self, name: str) -> str:
        path = self.bin_dir / name
        if not path.exists():
            raise BenchmarkError(f"{path} not found: install this project (pip install -e .) in the Python running "
                                 f"the benchmark, or point --bin_dir at the folder holding {name}")
        return str(path)

    def marks(self, run: TrainingRun) -> tuple[float, ...]:
        """The CPU minutes at which `run` checkpoints."""
        return run_marks(run, self.budget)

    def eval_marks(self, run: TrainingRun) -> tuple[float, ...]:
        """The CPU minutes whose checkpoints are evaluated."""
        return run_eval_marks(run, self.budget)

    def episodes(self, split: Split) -> int:
        """Evaluation episodes per task and evaluated mark."""
        return self.budget.tuning_eval_episodes if split == TUNING else self.budget.eval_episodes


def collect_job(layout: Layout, split: Split, folder: str | None = None, episodes_per_task: int | None = None,
                seed: int | None = None, scene: str | None = None, side: int | None = None) -> Job:
    """Expert demos of the split's tasks in the split's scene, stored at `side` pixels (default: the
    budget's): the budget's number per task with the split's demo seed, or `episodes_per_task` with `seed`
    (in `scene`) into the data root's `folder` (default: the split's folder of that side)."""
    side = side or layout.budget.image_size
    folder, scene = folder or split_folder(split, side, layout.budget), scene or split.scene
    per_task = layout.budget.demos_per_task if episodes_per_task is None else episodes_per_task
    root = layout.data_root / folder
    cmd = [layout.script("lerobot-pad-collect-metaworld"), "--tasks", ",".join(split.tasks), "--episodes_per_task",
           str(per_task), "--dataset.root", str(root), "--dataset.repo_id", dataset_repo_id(folder),
           "--image_size", str(side), "--seed", str(split.demo_seed if seed is None else seed),
           "--workers", "0", "--no_progress"]
    cmd += ["--scene", scene] if scene != "default" else []

    def done() -> bool:  # demos of another scene there: not done, and moved aside before collecting
        return _episodes(root) >= per_task * len(split.tasks) and recorded_scene(root) == scene

    def keep_another_scenes_demos(job: Job) -> None:
        """Demos of another scene at `root` (an earlier protocol's) are set aside, so that the collector starts
        this scene's dataset instead of refusing to mix the two."""
        if _episodes(root) and (found := recorded_scene(root)) != scene:
            set_aside(root, f"{found}_scene", f"demos of the {found} scene")

    return Job(f"data/{folder}", cmd, layout.output_dir / "logs" / f"collect_{folder}.log", done,
               prepare=keep_another_scenes_demos)


def _episodes(root: Path) -> int:
    """The episodes the LeRobotDataset at `root` holds (0: none there)."""
    info = root / "meta" / "info.json"
    return int(json.loads(info.read_text()).get("total_episodes", 0)) if info.exists() else 0


def set_aside(root: Path, label: str, what: str) -> None:
    """Moves the benchmark's dataset at `root`, which holds `what`, to `<root>.<label>`: kept, not read again
    (move it back by hand to use it), so that the job making `root` starts afresh.

    Raises:
        BenchmarkError: `<root>.<label>` exists already (nothing is overwritten).
    """
    aside = root.with_name(f"{root.name}.{label}")
    if aside.exists():
        raise BenchmarkError(f"{root} holds {what} and {aside} exists already: move one of them out of "
                             f"{root.parent}, then rerun")
    root.rename(aside)
    print(f"{root} held {what}: kept as {aside}", flush=True)


def mix_job(layout: Layout, folder: str, cmd: list[str], after: Sequence[str], scene: str = "default") -> Job:
    """lerobot-pad-mix-datasets writing the data root's `folder` (`cmd`, resumable); done when the
    mixture holds every episode of its plan, that plan was made from the same sources and settings as
    `cmd`'s, which names --robot, each --video, --robot_fraction and --max_robot_repeats, and its frames are
    of `scene`. Another mixture there (other sources or settings, or another scene's frames) is set aside
    before mixing."""
    from lerobot_pad.datasets.mixing.job import MIX_INFO

    root = layout.data_root / folder

    def value(flag: str) -> str:
        return cmd[cmd.index(flag) + 1]

    wanted = [value("--robot").split("=")[0], *(cmd[i + 1].split("=")[0] for i, a in enumerate(cmd) if a == "--video")]
    settings = (float(value("--robot_fraction")), int(value("--max_robot_repeats")))

    def recorded() -> dict | None:
        """The request and plan the mixture at `root` records (None: none there)."""
        path = root / MIX_INFO
        return json.loads(path.read_text()) if path.exists() else None

    def same_request(record: dict) -> bool:
        request = record["request"]
        sources = [request["robot"]["root"], *(v["root"] for v in request["videos"])]
        return sources == wanted and (request["robot_fraction"], request["max_robot_repeats"]) == settings

    def done() -> bool:
        record, episodes = recorded(), _episodes(root)
        return record is not None and episodes > 0 and recorded_scene(root) == scene and same_request(record) \
            and episodes >= len(record["plan"]["episodes"])

    def keep_another_mixture(job: Job) -> None:
        """A mixture of another scene, or made from other sources or settings, is set aside (the mixer would
        refuse to write into it); one of this request, part-written, is left for the mixer to finish."""
        if not _episodes(root):
            return
        if (found := recorded_scene(root)) != scene:
            set_aside(root, f"{found}_scene", f"a mixture of the {found} scene")
        elif (record := recorded()) is not None and not same_request(record):
            set_aside(root, "other_request", "a mixture of other sources or settings")

    return Job(f"data/{folder}", cmd, layout.output_dir / "logs" / f"data_{folder}.log", done, after=tuple(after),
               prepare=keep_another_mixture)


def train_job(layout: Layout, run: TrainingRun) -> Job:
    out = layout.train_dir(run)
    marks = layout.marks(run)

    def flags() -> list[str]:
        """The run's flags, with what only exists once the jobs before it ran: the episodes it trains on
        and the checkpoint it starts from."""
        checkpoint, minutes = start_point(layout, run)
        return train_flags(run, layout.budget, layout.data_root, layout.configs_dir, out, layout.cpu_speed,
                           episodes=chosen_episodes(layout.data_root / run.dataset_name_for(layout.budget), run),
                           start_checkpoint=checkpoint, start_minutes=minutes)

    def done() -> bool:
        rows = read_ledger(out)
        return bool(rows) and rows[-1].mark_minutes >= marks[-1] and all(r.cpu_speed for r in rows)

    def prepare(job: Job) -> None:
        """Resume from the newest checkpoint the ledger lists (a mark's or a resume point's; not through
        `last`, which a cut can leave missing); without one, or after checkpoints whose machine speed is
        unknown, start again in an empty folder."""
        point = read_resume_point(out)
        saved = [*read_ledger(out), *([point] if point else [])]
        newest = max(saved, key=lambda c: c.step) if saved else None
        config = Path(newest.checkpoint) / "pretrained_model" / "train_config.json" if newest else None
        fresh = [layout.script("lerobot-pad-train"), *flags()]
        if config is not None and config.exists() and all(c.cpu_speed for c in saved):
            cadence = [f for f in fresh if f.split("=", 1)[0] in CADENCE_FLAGS]
            job.cmd = [fresh[0], f"--config_path={config}", "--resume=true", *cadence]
        else:
            shutil.rmtree(out, ignore_errors=True)
            shutil.rmtree(latent_cache_dir(out), ignore_errors=True)  # a fresh run builds its own latents
            job.cmd = fresh

    after = [f"data/{run.dataset_name_for(layout.budget)}"]  # the job that collects or mixes its dataset
    after += [f"train/{run.start.name}"] if run.start is not None else []
    placeholder = [layout.script("lerobot-pad-train"), "<set when it starts>"] if run.start or run.video_only \
        else [layout.script("lerobot-pad-train"), *flags()]
    return Job(f"train/{run.name}", placeholder, layout.output_dir / "logs" / f"train_{run.name.replace('/', '_')}.log",
               done, after=tuple(after), prepare=prepare)


def chosen_episodes(root: Path, run: TrainingRun) -> list[int] | None:
    """The episodes of the dataset at `root` that `run` trains on: None for all of them, or for a
    pretraining the video episodes of a co-training mixture (from the plan it records)."""
    if not run.video_only:
        return None
    from lerobot_pad.datasets.mixing.job import MIX_INFO

    plan = json.loads((root / MIX_INFO).read_text())["plan"]
    return [i for i, (source, *_) in enumerate(plan["episodes"]) if source != 0]  # source 0: the robot


def mark_checkpoint(layout: Layout, run: TrainingRun, mark: float) -> CpuCheckpoint | None:
    """The ledger's row of `run`'s checkpoint at `mark` CPU-minutes (None: not saved yet)."""
    return next((r for r in read_ledger(layout.train_dir(run)) if r.mark_minutes == mark), None)


def needed_checkpoint(layout: Layout, run: TrainingRun, mark: float) -> CpuCheckpoint:
    """`mark_checkpoint`, for a job that cannot start without it."""
    row = mark_checkpoint(layout, run, mark)
    if row is None:
        raise BenchmarkError(f"{run.name}: no checkpoint at {mark:g} CPU-min in {layout.train_dir(run) / 'cpu_time.json'}")
    return row


def start_point(layout: Layout, run: TrainingRun) -> tuple[Path | None, float | None]:
    """(the pretrained_model folder `run` starts from, the reference CPU minutes spent to reach it): its
    `start` run's checkpoint at its last mark; (None, None) for a run that starts from scratch."""
    if run.start is None:
        return None, None
    last = layout.marks(run.start)[-1]
    row = mark_checkpoint(layout, run.start, last)
    if row is None:
        raise BenchmarkError(f"{run.name} starts from {run.start.name}, which has no checkpoint at {last:g} "
                             f"CPU-min in {layout.train_dir(run.start) / 'cpu_time.json'}")
    return Path(row.checkpoint) / "pretrained_model", round(row.cpu_s / 60, 4)


CHECKPOINT_FILE = "checkpoint.json"  # in an evaluation's folder: the checkpoint its episodes are of


def evaluated_checkpoint(row: CpuCheckpoint) -> dict:
    """What an evaluation's folder records of the checkpoint it evaluates (`CHECKPOINT_FILE`)."""
    return {"checkpoint": row.checkpoint, "step": row.step, "cpu_s": row.cpu_s}


def recorded_checkpoint(out: Path) -> dict | None:
    """What the evaluation in `out` recorded of its checkpoint (None: nothing, as before they recorded it)."""
    marker = out / CHECKPOINT_FILE
    return json.loads(marker.read_text()) if marker.exists() else None


def of_checkpoint(out: Path, row: CpuCheckpoint) -> bool:
    """Whether the evaluation in `out` is of the ledger's `row` (one made before evaluations recorded their
    checkpoint counts as of it)."""
    recorded = recorded_checkpoint(out)
    return recorded is None or recorded == evaluated_checkpoint(row)


def resumable_episodes(out: Path, checkpoint: dict, split: Split, image_size: int, n: int) -> list[dict]:
    """The episodes an evaluation cut off in `out` finished, to keep: the ended ones on the `split`'s frames
    (`image_size`, its scene), with the split's evaluation seed and the next ones in order (paired episodes
    depend on their seed alone), of the same `checkpoint`; at most n - 1, so that lerobot-eval runs at
    least one."""
    log_path = out / "episodes.jsonl"
    if not log_path.exists() or recorded_checkpoint(out) != checkpoint:
        return []
    ended = [r for r in read_episodes(log_path) if r["ended"] and split.on_its_frames(r, image_size)]
    kept = []
    for i, row in enumerate(ended[: n - 1]):
        if row.get("seed") != split.eval_seed + i:
            break
        kept.append({**row, "episode": i})
    return kept


def eval_jobs(layout: Layout, run: TrainingRun) -> list[Job]:
    """lerobot-pad-eval of each evaluated mark's checkpoint on each task of the run's split, paired, the
    last mark first (the comparison's deadline before its learning curve); an evaluation cut off goes on
    after the episodes it finished."""
    jobs = []
    n = layout.episodes(run.split)
    size = run.frames(layout.budget)
    scene = [f"--scene={run.split.scene}"] if run.split.scene != "default" else []
    for mark in sorted(layout.eval_marks(run), reverse=True):
        for task in run.split.tasks:
            out = layout.eval_dir(run, mark, task)
            log_path = out / "episodes.jsonl"

            def command(policy: str, first: int, count: int, task: str = task, out: Path = out,
                        log_path: Path = log_path) -> list[str]:
                return [layout.script("lerobot-pad-eval"), f"--policy.path={policy}", "--policy.device=cpu",
                        "--env.type=metaworld", f"--env.task={task}", f"--eval.n_episodes={count}",
                        "--eval.batch_size=1", f"--seed={first}", f"--output_dir={out}",
                        f"--episode_log={log_path}", "--paired_episodes=true", f"--image_size={size}",
                        *scene]

            def done(out: Path = out, log_path: Path = log_path, run: TrainingRun = run, mark: float = mark) -> bool:
                """Every episode evaluated, on frames of the demos' size (an older evaluation is redone), of the
                mark's checkpoint in the ledger."""
                row = mark_checkpoint(layout, run, mark)
                return row is not None and (out / "eval_info.json").exists() and log_path.exists() and \
                    of_checkpoint(out, row) and \
                    sum(r["ended"] and run.split.on_its_frames(r, size) for r in read_episodes(log_path)) >= n

            def prepare(job: Job, run: TrainingRun = run, mark: float = mark, out: Path = out,
                        command: Callable[..., list[str]] = command) -> None:
                row = needed_checkpoint(layout, run, mark)
                checkpoint = evaluated_checkpoint(row)
                kept = resumable_episodes(out, checkpoint, run.split, size, n)
                # the episodes cut off or of another checkpoint go, the kept ones are replaced in one step
                write_text(out / "episodes.jsonl", "".join(json.dumps(r) + "\n" for r in kept))
                for path in out.iterdir():
                    if path.name != "episodes.jsonl":
                        shutil.rmtree(path) if path.is_dir() else path.unlink()
                write_text(out / CHECKPOINT_FILE, json.dumps(checkpoint) + "\n")
                if kept:
                    print(f"{job.name}: {len(kept)} of {n} episodes done already; evaluating the rest", flush=True)
                job.cmd = command(str(Path(row.checkpoint) / "pretrained_model"), run.split.eval_seed + len(kept),
                                  n - len(kept))

            jobs.append(Job(f"eval/{run.name}/cpu{mark:g}min/{task}",
                            command("<set when it starts>", run.split.eval_seed, n),
                            layout.output_dir / "logs" / "eval" / f"{run.name.replace('/', '_')}_{mark:g}_{task}.log",
                            done, after=(f"train/{run.name}",), prepare=prepare))
    return jobs


def offline_jobs(layout: Layout, run: TrainingRun, test_folder: str) -> list[Job]:
    """lerobot-pad-evaluate-dataset of each of the run's checkpoints on the demos in the data root's
    `test_folder` (PAD: with its other modes; the diffusion policy: its actions), for a run with `offline`
    figures."""
    if not run.offline:
        return []
    if run.method not in ("pad", "diffusion"):
        raise BenchmarkError(f"{run.name}: offline figures measure PAD and diffusion-policy checkpoints only")
    test = layout.data_root / test_folder
    jobs = []
    for mark in layout.marks(run):
        out = layout.offline_path(run, mark)

        def prepare(job: Job, mark: float = mark) -> None:
            job.cmd[1] = f"--policy.path={Path(needed_checkpoint(layout, run, mark).checkpoint) / 'pretrained_model'}"

        cmd = [layout.script("lerobot-pad-evaluate-dataset"), "--policy.path=<set when it starts>",
               f"--dataset.root={test}", f"--dataset.repo_id={dataset_repo_id(test_folder)}", "--max_frames=96",
               f"--json={out}", *(["--modes"] if run.method == "pad" else [])]
        jobs.append(Job(f"offline/{run.name}/cpu{mark:g}min", cmd,
                        layout.output_dir / "logs" / "offline" / f"{run.name.replace('/', '_')}_{mark:g}.log",
                        out.exists, after=(f"train/{run.name}", f"data/{test_folder}"), prepare=prepare))
    return jobs


def with_their_data(data: list[Job], jobs: list[Job]) -> list[Job]:
    """`jobs`, after the jobs of `data` that they need (named in their `after`, or in that of a data job
    they need): a dataset no job uses is not made."""
    wanted, kept = {a for job in jobs for a in job.after}, []
    for job in reversed(data):  # a data job comes after the ones it needs
        if job.name in wanted:
            kept.insert(0, job)
            wanted |= set(job.after)
    return kept + jobs


def trainings_first(seeded: Sequence[tuple[int, Job]]) -> list[Job]:
    """The (training seed, job) pairs as one job list, seed by seed in the order the seeds first appear:
    each seed's trainings, then its other jobs, each in their own order. A seed's last training then
    takes the first free core instead of waiting behind its other runs' evaluations, so the seed's runs
    end sooner (one session has to train them all on one machine)."""
    seeds = list(dict.fromkeys(seed for seed, _ in seeded))
    return [job for seed in seeds for training in (True, False)
            for s, job in seeded if s == seed and job.name.startswith("train/") == training]


def run_jobs(jobs: Sequence[Job], cores: Sequence[int], launch: Launch = launch_process,
             sleep: Callable[[float], None] = time.sleep, poll_seconds: float = 2.0,
             grace_seconds: float = 60.0,
             finished: Callable[[str, bool], None] | None = None) -> dict[str, int]:
    """Runs the jobs not yet done, one per core, each pinned to its core, in list order once the jobs it
    comes `after` succeeded (a job after a failed one is skipped); `finished(name, ok)` is called as each
    ends, after a line that tells how many of the jobs are done. Returns {name: exit code} of those run."""
    state = {job.name: ("done" if job.done() else "todo") for job in jobs}
    for name, status in state.items():
        if status == "done":
            print(f"done already: {name}", flush=True)
    free, live, codes = list(cores), {}, {}
    try:
        while True:
            started = False
            for job in jobs:
                if not free:
                    break
                if state[job.name] != "todo":
                    continue
                blockers = [state.get(a, "done") for a in job.after]
                if "failed" in blockers or "skipped" in blockers:
                    state[job.name] = "skipped"
                    print(f"skipped: {job.name} (after a failed job)", flush=True)
                    continue
                if any(b != "done" for b in blockers):
                    continue
                if job.done():  # done since the stage began (by another benchmark on this folder)
                    state[job.name] = "done"
                    print(f"done already: {job.name}", flush=True)
                    continue
                if job.prepare is not None:
                    try:
                        job.prepare(job)
                    except BenchmarkError as err:  # this job cannot start; the others run on
                        state[job.name], codes[job.name] = "failed", 1
                        print(f"FAILED: {job.name}: {err}", flush=True)
                        continue
                core = free.pop(0)
                print(f"+ [core {core}] {shlex.join(job.cmd)}  > {job.log}", flush=True)
                live[job.name] = (launch(job.cmd, child_env(), job.log, cpus={core}), core)
                state[job.name] = "running"
                started = True
            for name, (child, core) in list(live.items()):
                if (code := child.poll()) is not None:
                    del live[name]
                    free.append(core)
                    codes[name] = code
                    ok = code == 0 and next(j for j in jobs if j.name == name).done()
                    state[name] = "done" if ok else "failed"
                    tally = sum(s == "done" for s in state.values())
                    print(f"{'finished' if ok else 'FAILED'}: {name} (exit {code}); {tally} of {len(jobs)} "
                          f"jobs done, {len(live)} running", flush=True)
                    if finished is not None:
                        finished(name, ok)
                    started = True  # a core is free: look again before deciding nothing is left
            if not live and not started:
                break  # nothing running, nothing startable: all done, failed or skipped
            sleep(poll_seconds)
    finally:
        children: list[Child] = [child for child, _ in live.values()]
        stop(children, grace_seconds)
    return codes
