"""The paper's tables from result folders: Appendix A (learned primitives) and the headline
transfer table (fewer steps for later tasks), beside the paper's numbers."""

from __future__ import annotations

import csv
import io
import os
import statistics

import numpy as np

from goalgebra import storage
from goalgebra.core.algebra import PRIMITIVES, TYPES, kind_of
from goalgebra.experiments.paper import APPENDIX_A, TRANSFER
from goalgebra.experiments.records import design_of, load_trials
from goalgebra.values.dqn_run import primitive_success


def primitives_table(runs: list[str], episodes: int, seed: int,
                     csv_path: str | None = None) -> str:
    """Appendix A: success over ``episodes`` per primitive, mean ± std across ``runs``."""
    per_task: dict[str, list[float]] = {p: [] for p in PRIMITIVES}
    for folder in runs:
        for task, success in primitive_success(folder, episodes, seed).items():
            per_task[task].append(success)
    rows = [(task, statistics.mean(v), statistics.stdev(v) if len(v) > 1 else 0.0,
             *APPENDIX_A[task]) for task, v in per_task.items()]
    lines = [f"| task primitive | success ({len(runs)} runs, {episodes} episodes) "
             "| paper (10 runs) |", "|---|---:|---:|"]
    lines += [f"| {t} | {m:.3f} ± {s:.3f} | {pm:.3f} ± {ps:.3f} |" for t, m, s, pm, ps in rows]
    if csv_path:
        _write_csv(csv_path, ["task", "success_mean", "success_std", "runs", "episodes",
                              "paper_mean", "paper_std"],
                   [[t, f"{m:.4f}", f"{s:.4f}", len(runs), episodes, pm, ps]
                    for t, m, s, pm, ps in rows])
    return "\n".join(lines)


def _write_csv(path: str, header: list[str], rows: list[list]) -> None:
    text = io.StringIO()
    writer = csv.writer(text, lineterminator="\n")
    writer.writerow(header)
    writer.writerows(rows)
    storage.write_atomic(path, text.getvalue())


# --- the headline transfer table ---------------------------------------------------------------


def reduction(first: np.ndarray, later: np.ndarray) -> float:
    """1 - mean(later) / mean(first): how many fewer steps a later task took than the first."""
    mean_first = float(np.mean(first))
    return float("nan") if mean_first == 0 else 1.0 - float(np.mean(later)) / mean_first


def reduction_interval(first: np.ndarray, later: np.ndarray, seed: int = 0
                       ) -> tuple[float, float]:
    """95% confidence interval of ``reduction`` over trials: a percentile bootstrap with the
    trials resampled in pairs (scipy). Where every resample gives the same value (identical
    trials) the interval is that value. A resample whose trials all solved task 1 at
    iteration 0 has no reduction (0 steps to divide by); with few trials such resamples
    occur, and the interval is taken over the others rather than lost."""
    import warnings

    from scipy.stats import bootstrap

    point = reduction(first, later)
    if len(first) < 2 or np.isnan(point) or (np.ptp(first) == 0 and np.ptp(later) == 0):
        return point, point
    with np.errstate(divide="ignore", invalid="ignore"), warnings.catch_warnings():
        # scipy warns (naming BCa whatever the method) when undefined resamples make its
        # interval NaN; they are dropped below instead
        warnings.filterwarnings("ignore", "The BCa confidence interval cannot be calculated")
        result = bootstrap((first, later), reduction, paired=True, vectorized=False,
                           n_resamples=2000, confidence_level=0.95, method="percentile",
                           rng=np.random.default_rng(seed))
    low, high = result.confidence_interval
    if np.isnan(low) or np.isnan(high):
        low, high = np.nanpercentile(result.bootstrap_distribution, [2.5, 97.5])
    return float(low), float(high)


def setting_of(folder: str) -> dict:
    """What a serial folder's trials were run with, in the table's terms."""
    config = storage.read_json(os.path.join(folder, "config.json"))
    if "baseline" in config:  # the non-compositional baseline: env rewards, no pretraining
        return {"design": "baseline", "init": "random", "feedback": "env",
                "distractors": config["baseline"]["num_distractors"]}
    translator, tune = config["translator"], config["finetune"]
    return {"design": design_of(folder, translator["design"]), "init": translator["init"],
            "feedback": tune["feedback"], "distractors": tune["num_distractors"]}


def transfer_row(folder: str) -> dict:
    """One setting's headline numbers from its trials."""

    records = load_trials(folder, required=True)
    steps = np.array([r["steps"] for r in records], dtype=float)
    row = {"folder": folder, **setting_of(folder), "trials": len(records),
           "task1_steps": float(steps[:, 0].mean()),
           "task2_reduction": float("nan"), "task2_ci": (float("nan"),) * 2,
           "last_reduction": float("nan"), "last_ci": (float("nan"),) * 2,
           "solved_at_zero_later": float((steps[:, 1:] == 0).mean()) if steps.shape[1] > 1
           else float("nan"),
           "capped": float(np.mean([not s for r in records for s in r["solved"]]))}
    if steps.shape[1] > 1:
        row["task2_reduction"] = reduction(steps[:, 0], steps[:, 1])
        row["task2_ci"] = reduction_interval(steps[:, 0], steps[:, 1])
        row["last_reduction"] = reduction(steps[:, 0], steps[:, -1])
        row["last_ci"] = reduction_interval(steps[:, 0], steps[:, -1])
    return row


def _pct(x: float) -> str:
    return "n/a" if x != x else f"{x:.0%}"


def _with_ci(x: float, ci: tuple[float, float]) -> str:
    return _pct(x) if ci[0] != ci[0] or ci[0] == ci[1] == x else \
        f"{_pct(x)} [{_pct(ci[0])}, {_pct(ci[1])}]"


def headline_table(folders: list[str], csv_path: str | None = None) -> str:
    """Markdown: per setting, the reduction of mean steps from task 1 to task 2 and to the
    last task with 95% bootstrap intervals, beside the paper's; the share of later tasks
    solved at iteration 0 and of tasks that hit the step cap."""
    rows = [transfer_row(f) for f in folders]
    lines = ["| setting | trials | task 1 steps | task 2: fewer steps [95% CI] | paper | "
             "last task: fewer steps [95% CI] | paper | later tasks solved at 0 | tasks at "
             "the cap |", "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        paper = [f"{x:.0%}" for x in TRANSFER[r["init"]]] if r["design"] != "baseline" \
            else ["at the cap", "at the cap"]  # the paper: learns a few tasks, then the cap
        name = f"{r['design']}, {r['init']}, {r['feedback']}, {r['distractors']} dist."
        if r["design"] == "baseline":
            name = f"baseline (no algebra), {r['feedback']}, {r['distractors']} dist."
        lines.append(f"| {name} | {r['trials']} | {r['task1_steps']:.1f} | "
                     f"{_with_ci(r['task2_reduction'], r['task2_ci'])} | {paper[0]} | "
                     f"{_with_ci(r['last_reduction'], r['last_ci'])} | {paper[1]} | "
                     f"{_pct(r['solved_at_zero_later'])} | {_pct(r['capped'])} |")
    if csv_path:
        keys = ["folder", "design", "init", "feedback", "distractors", "trials", "task1_steps",
                "task2_reduction", "last_reduction", "solved_at_zero_later", "capped"]
        _write_csv(csv_path, keys + ["task2_ci_low", "task2_ci_high", "last_ci_low",
                                     "last_ci_high", "paper_task2", "paper_last"],
                   [[r[k] for k in keys] + [*r["task2_ci"], *r["last_ci"],
                                            *TRANSFER[r["init"]]] for r in rows])
    return "\n".join(lines)


# --- REPORT.md ------------------------------------------------------------------------------------


def difficulty_by_type(difficulty: list[dict], seed: int = 0
                       ) -> dict[str, dict[str, tuple[float, float, float]]]:
    """Per design and object type: the mean first step translated right and its 95%
    percentile-bootstrap interval over the runs (scipy; unsolved runs count as their cap)."""
    from scipy.stats import bootstrap


    out: dict[str, dict[str, tuple[float, float, float]]] = {}
    for design in sorted({r["design"] for r in difficulty}):
        out[design] = {}
        for type_ in TYPES:
            steps = np.array([r["max_steps"] if r["first_right"] is None else r["first_right"]
                              for r in difficulty if r["design"] == design
                              and kind_of(r["task"])[1] == type_], dtype=float)
            if not len(steps):  # a run in pieces: no task of this type has run yet
                continue
            low = high = mean = float(steps.mean())
            if len(steps) > 1 and np.ptp(steps) > 0:
                ci = bootstrap((steps,), np.mean, n_resamples=2000, method="percentile",
                               rng=np.random.default_rng(seed)).confidence_interval
                low, high = float(ci.low), float(ci.high)
            out[design][type_] = (mean, low, high)
    return out


def difficulty_verdict(types: dict[str, tuple[float, float, float]]) -> str:
    """Which type is hardest, said only where its interval lies above every other's."""

    if len(types) < len(TYPES):
        return "no verdict yet: not every type has a run"
    hardest = max(types, key=lambda t: types[t][0])
    if all(types[hardest][1] > high for t, (_, _, high) in types.items() if t != hardest):
        return (f"{hardest} tasks are the hardest"
                + (", as the paper found" if hardest == "box" else
                   ", where the paper found box tasks hardest"))
    return ("no type is clearly the hardest (the 95% intervals overlap; the paper found box "
            "tasks hardest)")


def _effects(rows: list[dict]) -> list[str]:
    """Plain sentences on the effects the paper reports, from the measured rows."""
    by = {(r["design"], r["init"], r["feedback"], r["distractors"]): r for r in rows}
    lines = []
    for (design, init, feedback, d), r in sorted(by.items()):
        if design == "baseline":
            lines.append(f"- the baseline: {_pct(r['capped'])} of its tasks hit the step cap "
                         "(the paper: it learns the first few tasks, then stays at the cap).")
            continue
        paper = TRANSFER[init]
        for label, value, want in (("task 2", r["task2_reduction"], paper[0]),
                                   ("the last task", r["last_reduction"], paper[1])):
            if value != value:
                lines.append(f"- {design}, {init}, {feedback}, {d} distractor(s): {label} "
                             "reduction undefined (task 1 took 0 steps in every trial).")
            elif value < want:
                change = f"{_pct(value)} fewer" if value >= 0 else f"{_pct(-value)} more"
                lines.append(f"- {design}, {init}, {feedback}, {d} distractor(s): {label} took "
                             f"{change} steps than task 1, BELOW the paper's {want:.0%} fewer.")
    for design, feedback, d in sorted({(k[0], k[2], k[3]) for k in by}):
        pre, rand = by.get((design, "pretrained", feedback, d)), by.get((design, "random",
                                                                          feedback, d))
        if pre and rand and not pre["task2_reduction"] > rand["task2_reduction"]:
            lines.append(f"- {design}, {feedback}, {d} distractor(s): pretraining does not "
                         f"show the paper's effect on task 2 (pretrained "
                         f"{_pct(pre['task2_reduction'])}, random "
                         f"{_pct(rand['task2_reduction'])}).")
    return lines or ["- Every measured reduction is at or above the paper's."]


def _control_words(out: str) -> str:
    """What this folder's control is, read from a control setting's saved config (a run made
    before the control was made faithful keeps its own description)."""
    for name in sorted(os.listdir(os.path.join(out, "serial"))) if \
            os.path.isdir(os.path.join(out, "serial")) else []:
        path = os.path.join(out, "serial", name, "config.json")
        if name.startswith("control-pretrained") and os.path.exists(path):
            if storage.read_json(path)["translator"].get("pretraining"):
                return ("the paper's encoder-decoder made faithful (pretrained by BART's "
                        "denoising, `pretrained/`, the whole model fine-tuned with REINFORCE; "
                        "random: the same architecture untrained)")
            break
    return "the paper's encoder-decoder"


def write_report(out: str, settings, figures: dict[str, list[str]], config) -> str:
    """``out/REPORT.md``: the headline table beside the paper's numbers, plain statements
    where a result falls short of the paper's, and the figures."""
    folders = [os.path.join(out, "serial", s.name) for s in settings]

    folders = [f for f in folders + [os.path.join(out, "baseline")]
               if os.path.isdir(f) and load_trials(f)]
    table = headline_table(folders, csv_path=os.path.join(out, "table.csv"))
    rows = [transfer_row(f) for f in folders]
    meta = storage.read_json(os.path.join(out, "metadata.json"))
    lines = [f"# goalgebra reproduce --preset {config.preset}", "",
             f"goalgebra {meta.get('goalgebra')} (commit {meta.get('git_commit')}), torch "
             f"{meta.get('torch')}, {meta.get('cpus')} CPUs; started {meta.get('started')}.",
             *([] if "stopped" not in meta else [
                 "", f"**Not finished**: stopped at its time limit ({meta['stopped']}) with "
                 f"{meta['jobs_left']} jobs not started; the tables and figures hold the trials "
                 "finished so far, and the same command goes on."]),
             "", "## Tasks learned in series", "",
             "Fewer training steps for task 2 and for the last task than for task 1 (mean over "
             "trials; 95% percentile-bootstrap intervals over trials), beside the paper's "
             "(T5-small, pretrained 86% / 98%, random 6% / 80%). `best` is the pointer "
             f"translator, `control` {_control_words(out)} on the paper's protocol"
             + (" (shortened in this preset: see metadata.json)" if config.preset == "quick"
                else "") + ".", "", table, "", "Where the measured result falls short of the "
             "paper's, or an effect it reports does not appear:", "", *_effects(rows), ""]
    rel = {k: [os.path.relpath(p, out) for p in v if p.endswith(".png")]
           for k, v in figures.items()}
    for key, title in (("fig3", "Fig. 3a-e: training steps per task position"),
                       ("fig3f", "Fig. 3f: the non-compositional baseline"),
                       ("zero_shot", "Zero-shot reading after each task (best design)"),
                       ("fig4", "Fig. 4: translation difficulty, each task learned alone")):
        for path in rel.get(key, []):
            lines += [f"### {title}", "", f"![{title}]({path})", ""]
    difficulty = storage.read_jsonl(os.path.join(out, "difficulty.jsonl"))
    if difficulty:
        for design, types in difficulty_by_type(difficulty).items():
            lines.append(f"- Difficulty, {design}: mean first step translated right, by type "
                         "[95% CI]: " + ", ".join(f"{t} {m:.1f} [{lo:.1f}, {hi:.1f}]"
                                                  for t, (m, lo, hi) in types.items())
                         + f"; {difficulty_verdict(types)}.")
    path = os.path.join(out, "REPORT.md")
    storage.write_atomic(path, "\n".join(lines) + "\n")
    return path
