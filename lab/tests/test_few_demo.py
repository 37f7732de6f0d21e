"""The few-demo experiment (lerobot_pad_lab.few_demo): its runs come from the sweep's winners and
the held-out split, the robot runs train on the first demos of each task and the pretraining on a
mixture's video episodes only, the adapted run starts from the pretraining's checkpoint with its CPU
minutes counted, and the benchmark's fewdemo stage lists the jobs in the order they need."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
from test_comparison import FakeLeRobotTrain
from test_mixing import make_source

from lerobot_pad.datasets.mixing import MixConfig, SourceSpec, mix_datasets
from lerobot_pad_lab import few_demo
from lerobot_pad_lab.cli.train import BudgetSpent, CpuCadence, install
from lerobot_pad_lab.cpu_time import CpuCheckpoint, read_ledger, write_ledger
from lerobot_pad_lab.jobs import BenchmarkError, Layout, chosen_episodes, mix_job, offline_jobs, train_job
from lerobot_pad_lab.protocol import HELDOUT, TUNING, Budget, sweeps
from lerobot_pad_lab.results import gather_offline, is_complete, read_results, write_results

pytestmark = pytest.mark.filterwarnings("ignore::RuntimeWarning", "ignore::UserWarning")

BIN = Path(sys.executable).parent
WINNERS = {"pad": "pad_lr3e-4_32", "diffusion": "dp_48", "act": "act_48"}
TASKS = ["press the button", "open the drawer", "close the door"]


def _runs() -> dict[tuple[str, int], object]:
    return {(r.config, r.seed): r for r in few_demo.few_demo_runs(WINNERS, Budget())}


def test_the_runs_are_the_sweep_winners_on_the_held_out_split_with_three_demos_per_task():
    table, runs = sweeps(Budget()), _runs()
    assert {seed for _, seed in runs} == set(few_demo.FEW_DEMO.train_seeds) == {1, 2, 3}
    # each run carries its method's winner's own settings, written out here rather than read from the sweep
    # (WINNERS: PAD at lr 3e-4, DP and ACT at 48 px), and nothing tuned on these tasks
    distinctive = {"pad": "--policy.optimizer_lr=3e-4", "diffusion": "--policy.resize_shape=[48,48]",
                   "act": '"shape": [3, 48, 48]'}
    for run in runs.values():
        assert run.split.tasks == HELDOUT.tasks and run.split.eval_seed == HELDOUT.eval_seed
        assert any(distinctive[run.method] in flag for flag in run.flags), (run.config, run.flags)
        assert not any("optimizer_lr=3e-4" in flag for flag in run.flags) or run.method == "pad"
        method_flags = table[run.method][WINNERS[run.method]]
        assert run.flags[:len(method_flags)] == method_flags  # the winner's flags come first
    for config, method in (("pad_robot", "pad"), ("dp_robot", "diffusion"), ("act_robot", "act")):
        run = runs[config, 1]
        assert (run.method, run.dataset) == (method, few_demo.ROBOT)
        assert run.marks == few_demo.MARKS and run.eval_marks == few_demo.ENV_EVAL_MARKS
    video, adapt = runs["pad_video", 2], runs["pad_pretrain_adapt", 2]
    assert video.video_only and video.dataset == few_demo.MIXTURE and video.eval_marks == ()
    assert adapt.start == video and adapt.dataset == few_demo.ROBOT
    assert video.marks == (few_demo.PRETRAIN_MINUTES,) == (10.0,) and adapt.marks == (20.0, 40.0)  # 40 in all
    assert {(c, r.offline) for (c, _), r in runs.items() if not r.offline} == {("act_robot", False)}
    assert runs["pad_cotrain_independent", 3].flags[-1] == "--policy.noise_levels=independent"
    order = [(r.config, r.seed) for r in few_demo.few_demo_runs(WINNERS, Budget())]
    assert order.index(("pad_video", 1)) < order.index(("pad_pretrain_adapt", 1)) < order.index(("pad_robot", 2))
    assert {c for _, c in few_demo.REPORTED} == {c for c, _ in runs}


def test_the_mixture_takes_the_robot_demos_and_every_other_demo_as_video(tmp_path):
    cmd = few_demo.mix_command("mix", tmp_path)
    heldout = f"{tmp_path / HELDOUT.name}={HELDOUT.repo_id}"
    tuning = f"{tmp_path / few_demo.TUNING_VIDEO}=local/fair_{few_demo.TUNING_VIDEO}"  # in the experiment's scene
    assert cmd[cmd.index("--robot") + 1] == f"{tmp_path / few_demo.ROBOT}=local/fair_{few_demo.ROBOT}"
    videos = [cmd[i + 1] for i, a in enumerate(cmd) if a == "--video"]
    skips = [cmd[i + 1] for i, a in enumerate(cmd) if a == "--video_skip_episodes_per_task"]
    assert list(zip(videos, skips, strict=True)) == [(heldout, "3"), (tuning, "0")]  # no demo is robot and video
    assert cmd[cmd.index("--robot_fraction") + 1] == "0.7"


@pytest.fixture(scope="module")
def data_root(tmp_path_factory) -> Path:
    """A benchmark data root: the robot demos (one per task) and the co-training mixture of them with the
    held-out split's other demos as video."""
    root = tmp_path_factory.mktemp("data")
    heldout = make_source(root / HELDOUT.name, fps=10, size=16, dim=4, lengths=[6, 7, 8] * 3,
                          tasks=[t for t in TASKS for _ in range(3)], colour=(200, 30, 30))
    robot = make_source(root / few_demo.ROBOT, fps=10, size=16, dim=4, lengths=[6, 6, 6], tasks=TASKS,
                        colour=(200, 30, 30))
    mix_datasets(MixConfig(robot=SourceSpec(robot, "local/robot"),
                           videos=(SourceSpec(heldout, "local/heldout", skip_per_task=1),),
                           root=root / few_demo.MIXTURE, repo_id="local/mix", progress=False, robot_fraction=0.5,
                           image_writer_threads=1))
    return root


def _pose_is_pad_of_episodes(root: Path) -> dict[int, set[bool]]:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    rows = LeRobotDataset("local/mix", root=root).hf_dataset.with_format(None).select_columns(
        ["episode_index", "pose_is_pad"])[:]
    out: dict[int, set[bool]] = {}
    for episode, pad in zip(rows["episode_index"], rows["pose_is_pad"], strict=True):
        out.setdefault(int(episode), set()).add(bool(pad))
    return out


def test_the_pretraining_trains_on_the_mixtures_video_episodes_and_the_others_on_all(data_root):
    runs = _runs()
    video = chosen_episodes(data_root / few_demo.MIXTURE, runs["pad_video", 1])
    flags = _pose_is_pad_of_episodes(data_root / few_demo.MIXTURE)
    assert video and set(video) == {e for e, pads in flags.items() if pads == {True}}  # action-free, all of them
    assert all(flags[e] == {False} for e in set(flags) - set(video))
    for config in ("pad_robot", "dp_robot", "pad_cotrain", "pad_pretrain_adapt"):
        assert chosen_episodes(data_root / runs[config, 1].dataset_name_for(Budget()), runs[config, 1]) is None


def test_a_mixture_is_done_only_if_made_from_the_same_sources_and_settings(data_root, tmp_path):
    layout = Layout(tmp_path, tmp_path / "cfg", BIN, Budget())
    (tmp_path / "data").symlink_to(data_root, target_is_directory=True)
    robot, video = f"{data_root / few_demo.ROBOT}=local/robot", f"{data_root / HELDOUT.name}=local/heldout"

    def job(fraction: str, repeats: str, *videos: str):
        cmd = ["mix", "--robot", robot, *(a for v in videos for a in ("--video", v)), "--robot_fraction", fraction,
               "--max_robot_repeats", repeats]
        return mix_job(layout, few_demo.MIXTURE, cmd, after=())

    assert job("0.5", "10", video).done()  # the fixture's mixture
    assert not job("0.5", "30", video).done()  # another plan: set aside before the mixer runs
    assert not job("0.7", "10", video).done()
    assert not job("0.5", "10", video, video).done()
    cmd = ["mix", "--robot", robot, "--video", video, "--robot_fraction", "0.5", "--max_robot_repeats", "10"]
    assert not mix_job(layout, few_demo.MIXTURE, cmd, after=(), scene="fast").done()  # of the default scene


def test_another_mixture_is_set_aside_before_mixing(data_root, tmp_path):
    import shutil

    layout = Layout(tmp_path, tmp_path / "cfg", BIN, Budget())
    root = tmp_path / "data" / few_demo.MIXTURE
    shutil.copytree(data_root / few_demo.MIXTURE, root)
    robot, video = f"{data_root / few_demo.ROBOT}=local/robot", f"{data_root / HELDOUT.name}=local/heldout"

    def job(repeats: str, scene: str = "default"):
        cmd = ["mix", "--robot", robot, "--video", video, "--robot_fraction", "0.5", "--max_robot_repeats", repeats]
        return mix_job(layout, few_demo.MIXTURE, cmd, after=(), scene=scene)

    same = job("10")
    same.prepare(same)  # this request's mixture stays, for the mixer to finish or find done
    assert same.done() and root.exists()
    other = job("30")
    other.prepare(other)  # other settings: kept aside, so that the mixer starts afresh
    assert not root.exists() and (tmp_path / "data" / f"{few_demo.MIXTURE}.other_request" / "meta" / "info.json").exists()
    shutil.copytree(data_root / few_demo.MIXTURE, root)
    with pytest.raises(BenchmarkError, match="other_request exists already"):
        other.prepare(other)  # nothing is overwritten
    fast = job("10", scene="fast")
    fast.prepare(fast)  # frames of another scene than the experiment's
    assert not root.exists() and (tmp_path / "data" / f"{few_demo.MIXTURE}.default_scene").exists()


def test_the_adapted_run_fine_tunes_the_pretraining_checkpoint_and_counts_its_minutes(data_root, tmp_path):
    layout = Layout(tmp_path, tmp_path / "cfg", BIN, Budget(), cpu_speed=1.3)
    (tmp_path / "data").symlink_to(data_root, target_is_directory=True)
    runs = _runs()
    video, adapt = runs["pad_video", 1], runs["pad_pretrain_adapt", 1]
    job = train_job(layout, adapt)
    assert set(job.after) == {f"data/{few_demo.ROBOT}", f"train/{video.name}"}
    with pytest.raises(BenchmarkError, match="has no checkpoint at 10 CPU-min"):
        job.prepare(job)
    checkpoint = tmp_path / "train" / video.name / "checkpoints" / "000300"
    write_ledger(layout.train_dir(video), [10], [CpuCheckpoint(10.0, 300, 601.0, 700.0, 0.0, 1.0, str(checkpoint),
                                                               cpu_speed=1.3)])
    job.prepare(job)
    assert f"--policy.path={checkpoint / 'pretrained_model'}" in job.cmd
    assert not any(a.startswith(("--config_path=", "--policy.type=")) for a in job.cmd)  # the checkpoint's policy
    assert "--policy.optimizer_lr=3e-4" in job.cmd  # the winner's own flags stay
    # the pretraining's own CPU minutes at its checkpoint (601 s), not its nominal mark
    assert job.cmd[-3:] == ["--cpu_minutes_before=10.0167", "--checkpoint_cpu_minutes=20,40", "--cpu_speed=1.3"]
    assert f"--dataset.root={tmp_path / 'data' / few_demo.ROBOT}" in job.cmd
    assert not any(a.startswith("--dataset.episodes") for a in job.cmd)
    out = layout.train_dir(adapt)  # cut after its 20-minute checkpoint: it resumes, its count goes on from there
    (out / "checkpoints" / "000500" / "pretrained_model").mkdir(parents=True)
    (out / "checkpoints" / "000500" / "pretrained_model" / "train_config.json").write_text("{}")
    write_ledger(out, [20, 40], [CpuCheckpoint(20.0, 500, 1201.0, 1300.0, 0.0, 1.0, str(out / "checkpoints" / "000500"),
                                               cpu_speed=1.3)])
    job.prepare(job)
    assert "--resume=true" in job.cmd and job.cmd[-2:] == ["--checkpoint_cpu_minutes=20,40", "--cpu_speed=1.3"]
    assert not any(a.startswith("--cpu_minutes_before") for a in job.cmd)  # the ledger's 1201 s include it

    pretrain = train_job(layout, video)
    pretrain.prepare(pretrain)
    assert pretrain.after == (f"data/{few_demo.MIXTURE}",)
    assert any(a.startswith("--dataset.episodes=[") for a in pretrain.cmd)
    assert pretrain.cmd[-2:] == ["--checkpoint_cpu_minutes=10", "--cpu_speed=1.3"]
    assert not offline_jobs(layout, runs["act_robot", 1], few_demo.TEST)  # the figures are PAD's and DP's
    offline = offline_jobs(layout, adapt, few_demo.TEST)
    assert [j.name.rsplit("/", 1)[1] for j in offline] == ["cpu20min", "cpu40min"] and "--modes" in offline[0].cmd


def test_minutes_spent_before_a_run_count_towards_its_marks(tmp_path):
    loop = FakeLeRobotTrain(tmp_path, cpu_per_step=6.0)
    clock = iter(range(0, 10**6, 2))
    cadence = CpuCadence([1.0, 1.5], clock=lambda: next(clock), cpu=lambda: loop.cpu_now, minutes_before=0.5)
    install(loop, loop.config_class, cadence)
    with pytest.raises(BudgetSpent):
        loop.train(steps=1000)
    assert loop.saved == [5, 10]  # 30 s before + 5 x 6 s = 60 s; + 10 x 6 = 90 s
    assert [(r.mark_minutes, r.cpu_s) for r in read_ledger(tmp_path)] == [(1.0, 60.0), (1.5, 90.0)]


def test_a_sweep_with_one_methods_winner_keeps_running_and_the_later_stages_wait(tmp_path, monkeypatch):
    """winners.json holds a method once its sweep is done; until every method's is, the held-out and
    few-demo stages refuse, and the tables are still written after each job."""
    from lerobot_pad_lab.cli import comparison as cli

    results = tmp_path / "results"
    results.mkdir()
    (results / "winners.json").write_text(json.dumps({"pad": {"config": "pad_32", "cpu_minutes": 20, "success": {}}}))
    monkeypatch.setattr(cli, "run_jobs", lambda jobs, cores, finished=None, **kw: finished and finished("x", True) or {})
    common = ["--output_dir", str(tmp_path / "out"), "--results_dir", str(results), "--bin_dir", str(BIN),
              "--cpu_speed", "1"]
    assert cli.main(["--stages", "tune,table", *common]) == 0
    assert (results / "results.md").exists()
    assert cli.main(["--stages", "fewdemo", *common]) == 1  # refused: a BenchmarkError, not a KeyError


def test_the_fewdemo_stage_lists_data_then_each_seeds_runs_and_its_tables(tmp_path, monkeypatch):
    from lerobot_pad_lab.cli import comparison as cli

    started: list[str] = []
    monkeypatch.setattr(cli, "run_jobs", lambda jobs, cores, **kw: started.extend(j.name for j in jobs) or {})
    winners = ",".join(f"{m}={c}" for m, c in WINNERS.items())
    assert cli.main(["--stages", "fewdemo", "--output_dir", str(tmp_path / "out"), "--results_dir",
                     str(tmp_path / "results"), "--bin_dir", str(BIN), "--cpu_speed", "1", "--winners", winners]) == 0
    data = [n for n in started if n.startswith("data/")]
    assert started[:len(data)] == data  # every dataset before the first training
    # the held-out demos the mixture takes its video from (stored at the budget's side), then the experiment's
    assert data[-5:] == ["data/heldout", f"data/{few_demo.TUNING_VIDEO}", f"data/{few_demo.ROBOT}",
                         f"data/{few_demo.TEST}", f"data/{few_demo.MIXTURE}"]
    trains = [n for n in started if n.startswith("train/")]
    assert len(trains) == len(set(trains)) == 7 * 3
    assert trains.index("train/few_demo/pad_video/seed1") < trains.index("train/few_demo/pad_pretrain_adapt/seed1")
    assert "eval/few_demo/act_robot/seed1/cpu40min/button-press-v3" in started
    assert not any(n.startswith("eval/few_demo/pad_video") for n in started)  # a pretraining is not evaluated
    assert "offline/few_demo/dp_robot/seed2/cpu10min" in started

    started.clear()  # both stages: one list, the held-out runs first
    assert cli.main(["--stages", "heldout,fewdemo", "--output_dir", str(tmp_path / "out"), "--results_dir",
                     str(tmp_path / "results"), "--bin_dir", str(BIN), "--cpu_speed", "1", "--winners", winners]) == 0
    assert started[:4] == ["data/heldout_32", "data/heldout_48", "data/heldout", f"train/heldout/{WINNERS['pad']}/seed1"]
    assert started.index(f"data/{few_demo.TUNING_VIDEO}") > started.index(f"eval/heldout/{WINNERS['act']}/seed3/cpu40min/window-open-v3")
    assert "train/few_demo/pad_robot/seed3" in started

    # alone: its demos still come first, at the sides its runs read and no other
    for stage, data in (("heldout", ["data/heldout_32", "data/heldout_48"]),
                        ("tune", ["data/tuning_32", "data/tuning_48", "data/tuning_64", "data/tuning"])):
        started.clear()
        assert cli.main(["--stages", stage, "--output_dir", str(tmp_path / "out"), "--results_dir",
                         str(tmp_path / "results"), "--bin_dir", str(BIN), "--cpu_speed", "1", "--winners", winners]) == 0
        assert started[:len(data)] == data and started[len(data)].startswith("train/")
        assert len([n for n in started if n.startswith("data/")]) == len(data)


def test_every_job_a_stage_lists_comes_after_jobs_of_the_same_list(tmp_path, monkeypatch):
    """run_jobs counts a job missing from its list as done: each stage's list holds what its jobs need."""
    from lerobot_pad_lab.cli import comparison as cli

    lists: list[list] = []
    monkeypatch.setattr(cli, "run_jobs", lambda jobs, cores, **kw: lists.append(list(jobs)) or {})
    winners = ",".join(f"{m}={c}" for m, c in WINNERS.items())
    for stages in ("collect", "tune", "heldout", "fewdemo", "heldout,fewdemo", "collect,tune,heldout,fewdemo"):
        lists.clear()
        assert cli.main(["--stages", stages, "--output_dir", str(tmp_path / "out"), "--results_dir",
                         str(tmp_path / "results"), "--bin_dir", str(BIN), "--cpu_speed", "1", "--winners", winners]) == 0
        for jobs in lists:
            names = [j.name for j in jobs]
            assert len(names) == len(set(names)), stages
            for at, job in enumerate(jobs):
                assert all(a in names[:at] for a in job.after), (stages, job.name, job.after)


def test_offline_figures_are_gathered_committed_and_tabled(tmp_path):
    budget = Budget()
    layout = Layout(tmp_path / "out", tmp_path / "cfg", BIN, budget)
    run = _runs()["pad_robot", 1]
    rows = []
    for mark, ratio in ((10.0, 0.5), (20.0, 0.4), (40.0, 0.3)):
        rows.append(CpuCheckpoint(mark, int(10 * mark), 60 * mark, 70 * mark, 0.0, 1.0, "c", cpu_speed=1.0))
        path = layout.offline_path(run, mark)
        path.parent.mkdir(parents=True)
        path.write_text(json.dumps({"action_first_ratio": ratio, "action_chunk_ratio": ratio + 0.1,
                                    "image_ratio": [1.1, 0.8, 0.7], "forward_dynamics_image_ratio": [1.0, 0.7, 0.6],
                                    "inverse_dynamics_action_first_ratio": ratio - 0.1}))
    write_ledger(layout.train_dir(run), list(few_demo.MARKS), rows)
    offline = gather_offline(layout, [run])
    assert [(r["mark_minutes"], r["action_first_ratio"]) for r in offline] == [(10.0, "0.5000"), (20.0, "0.4000"),
                                                                               (40.0, "0.3000")]
    episodes = [{"split": "few_demo", "method": "pad", "config": "pad_robot", "seed": 1, "mark_minutes": 40.0,
                 "step": 400, "cpu_s": 2400.0, "cpu_speed": 1.0, "task": task, "episode": e, "success": int(e < 7),
                 "steps": 50, "return": 1.0, "initial_state": f"[{e}]", "image_size": budget.image_size,
                 "scene": few_demo.FEW_DEMO.scene}
                for task in HELDOUT.tasks for e in range(10)]
    write_results(tmp_path / "results", episodes, [], budget, TUNING.tasks, HELDOUT.tasks, dict(WINNERS), offline)
    text = (tmp_path / "results" / "results.md").read_text()
    assert "## Few demos plus action-free video" in text
    assert "| pad | pad_robot | 40 | 1 | 70% | 70% | 70% | 70% | 70% |" in text
    assert "| pad | pad_robot | 20 | 1 | 200 | 0.40 | 0.50 | 1.10 / 0.80 / 0.70 | 1.00 / 0.70 / 0.60 | 0.30 |" in text
    assert "| pad_robot | act_robot |" not in text  # no paired difference without the other run's episodes
    act_episodes = [dict(r, method="act", config="act_robot", success=int(r["episode"] < 5)) for r in episodes]
    write_results(tmp_path / "both", episodes + act_episodes, [], budget, TUNING.tasks, HELDOUT.tasks, dict(WINNERS))
    assert "| pad_robot | act_robot | 40 | 1 / 1 | 40 | +20.0 |" in (tmp_path / "both" / "results.md").read_text()
    committed = read_results(tmp_path / "results")
    assert committed[2][0]["config"] == "pad_robot"
    training = [{"split": "few_demo", "method": "pad", "config": "pad_robot", "seed": 1, "mark_minutes": m,
                 "cpu_speed": 1.0} for m in few_demo.MARKS]
    assert is_complete(layout, run, committed[0], training, committed[2])
    # a run cut before its offline figures were made is not complete: they are made on the next machine
    assert not is_complete(layout, run, committed[0], training, committed[2][:2])
    act = _runs()["act_robot", 1]
    act_rows = [dict(r, method="act", config="act_robot") for r in committed[0]]
    assert is_complete(layout, act, act_rows, [dict(r, config="act_robot") for r in training])  # no figures: ACT
