"""A Meta-World task suite through lerobot-eval: run it on a checkpoint (as lerobot-pad-eval: LeRobot's
lerobot-eval without its videos unless --max_episodes_rendered=N is passed on),
read its per-task successes from eval_info.json, and write the success table (Markdown, CSV, bar chart)
with one column per policy, like the paper's appendix table."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

SuccessTable = dict[str, tuple[float, int]]  # {task: (success rate in [0, 1], episodes)}


def run_lerobot_eval(policy_path: str, tasks: str, n_episodes: int, batch_size: int, output_dir: Path,
                     extra: list[str]) -> Path:
    """Runs the installed lerobot-pad-eval, lerobot-eval rendering no video by default (`extra`: more of its
    flags, passed on, `--max_episodes_rendered=N` among them); returns its output folder."""
    evaluator = Path(sys.executable).with_name("lerobot-pad-eval")
    cmd = [str(evaluator), f"--policy.path={policy_path}", "--env.type=metaworld", f"--env.task={tasks}",
           f"--eval.n_episodes={n_episodes}", f"--eval.batch_size={batch_size}", f"--output_dir={output_dir}",
           *extra]
    print("+", " ".join(cmd), flush=True)
    subprocess.run(cmd, check=True)
    return output_dir


def per_task_success(eval_dir: Path) -> SuccessTable:
    """{task: (success rate in [0, 1], episodes)} from lerobot-eval's eval_info.json."""
    info = json.loads((Path(eval_dir) / "eval_info.json").read_text())
    rates: dict[str, list[float]] = {}
    for entry in info.get("per_task", []):
        successes = entry["metrics"].get("successes", [])
        rates.setdefault(entry["task_group"], []).extend(float(s) for s in successes)
    if not rates:
        raise ValueError(f"{eval_dir}/eval_info.json has no per-task results (not a Meta-World lerobot-eval run?)")
    return {task: (sum(v) / len(v), len(v)) for task, v in rates.items()}


def write_table(results: dict[str, SuccessTable], output_dir: Path) -> list[Path]:
    """One row per task, one column per policy, plus the average; writes success.md, success.csv and
    success.png in output_dir and returns their paths."""
    try:
        import matplotlib
    except ModuleNotFoundError as error:
        raise ModuleNotFoundError("The success chart needs matplotlib: pip install 'lerobot_policy_pad[viz]'.") from error

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    output_dir.mkdir(parents=True, exist_ok=True)
    names = list(results)
    tasks = sorted({t for r in results.values() for t in r})
    average = {n: sum(results[n][t][0] for t in tasks if t in results[n]) / max(1, len(results[n])) for n in names}

    def cell(name: str, task: str) -> str:
        return f"{results[name][task][0]:.2f}" if task in results[name] else "n/a"

    episodes = {t: max(results[n].get(t, (0, 0))[1] for n in names) for t in tasks}
    md = ["| task | episodes | " + " | ".join(names) + " |", "|---|---|" + "---|" * len(names)]
    md += [f"| {t} | {episodes[t]} | " + " | ".join(cell(n, t) for n in names) + " |" for t in tasks]
    md.append("| **average** | | " + " | ".join(f"**{100 * average[n]:.1f}%**" for n in names) + " |")
    md_path = output_dir / "success.md"
    md_path.write_text("\n".join(md) + "\n")

    csv_path = output_dir / "success.csv"
    with csv_path.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["task", "episodes", *names])
        for t in tasks:
            writer.writerow([t, episodes[t], *(results[n][t][0] if t in results[n] else "" for n in names)])
        writer.writerow(["average", "", *(average[n] for n in names)])

    fig, ax = plt.subplots(figsize=(max(4, 1.2 * len(tasks) * len(names) / 2 + 2), 3.2))
    width = 0.8 / len(names)
    for i, name in enumerate(names):
        xs = [j + i * width for j in range(len(tasks))]
        ax.bar(xs, [results[name].get(t, (0, 0))[0] for t in tasks], width, label=f"{name} ({100 * average[name]:.0f}%)")
    ax.set_xticks([j + 0.4 - width / 2 for j in range(len(tasks))], tasks, rotation=20, ha="right", fontsize=8)
    ax.set_ylim(0, 1)
    ax.set_ylabel("success rate")
    ax.legend(fontsize=8)
    fig.tight_layout()
    png_path = output_dir / "success.png"
    fig.savefig(png_path, dpi=120)
    plt.close(fig)
    return [md_path, csv_path, png_path]
