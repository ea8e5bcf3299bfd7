"""Figures from trial records: zero-shot reading against tasks learned (``goalgebra plot``),
and the paper's Fig. 3a-e, 3f and 4 from a reproduce folder. Reads records only; imports no
other experiment."""

from __future__ import annotations

import os

import numpy as np

from goalgebra import storage
from goalgebra.core.algebra import CONJUNCTIONS, TYPES, kind_of
from goalgebra.experiments.records import load_trials


def plot_serial(runs: list[str], out: str) -> None:
    """One figure with two panels, one line per run folder (mean over its trials), saved as
    ``out`` (PNG or PDF); the numbers behind it go to ``out`` with ``.csv``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (zero_ax, other_ax, synonym_ax, steps_ax) = plt.subplots(1, 4, figsize=(18, 3.8))
    rows = ["run,tasks_learned,zero_shot_mean,other_wordings_mean,synonyms_mean,steps_mean"]
    for run in runs:
        records = load_trials(run, required=True)
        zero = np.array([[np.mean(z) for z in r["zero_shot"]] for r in records]).mean(0)
        other = np.array([[np.mean(z) for z in r["other_wordings"]] for r in records]).mean(0)
        synonyms = (np.array([[np.mean(z) for z in r["synonyms"]] for r in records]).mean(0)
                    if records[0].get("synonyms") else None)  # not read by older runs
        steps = np.array([r["steps"] for r in records], dtype=float).mean(0)
        name = os.path.basename(os.path.normpath(run))
        zero_ax.plot(range(len(zero)), zero, marker="o", ms=3, label=name)
        other_ax.plot(range(len(other)), other, marker="o", ms=3, label=name)
        if synonyms is not None:
            synonym_ax.plot(range(len(synonyms)), synonyms, marker="o", ms=3, label=name)
        steps_ax.plot(range(1, len(steps) + 1), steps, marker="o", ms=3, label=name)
        for k in range(len(zero)):
            step = f"{steps[k - 1]:.2f}" if k else ""
            synonym = f"{synonyms[k]:.4f}" if synonyms is not None else ""
            rows.append(f"{name},{k},{zero[k]:.4f},{other[k]:.4f},{synonym},{step}")
    zero_ax.set(xlabel="tasks learned", ylabel="zero-shot accuracy on the 18 missions",
                ylim=(-0.02, 1.02))
    other_ax.set(xlabel="tasks learned", ylabel="zero-shot, 54 missions in other wordings",
                 ylim=(-0.02, 1.02))
    synonym_ax.set(xlabel="tasks learned", ylabel="zero-shot, 14 missions with synonyms",
                   ylim=(-0.02, 1.02))
    steps_ax.set(xlabel="task position in the series", ylabel="training steps to solve (mean)")
    steps_ax.set_yscale("symlog", linthresh=1)
    zero_ax.legend(fontsize=7)
    fig.tight_layout()
    storage.write_with(out, lambda tmp: fig.savefig(tmp, dpi=120))
    plt.close(fig)
    storage.write_atomic(os.path.splitext(out)[0] + ".csv", "\n".join(rows) + "\n")


# --- the paper's figures, from a reproduce folder ------------------------------------------------

FIG3_PANELS = [
    ("a", "pretraining, env feedback", [("pretrained", "env", 1), ("random", "env", 1)]),
    ("b", "pretraining, logic feedback", [("pretrained", "logic", 1), ("random", "logic", 1)]),
    ("c", "env vs logic feedback, random init", [("random", "env", 1), ("random", "logic", 1)]),
    ("d", "env vs logic feedback, pretrained", [("pretrained", "env", 1),
                                                ("pretrained", "logic", 1)]),
    ("e", "pretraining, 4 distractors, env feedback", [("pretrained", "env", 4),
                                                        ("random", "env", 4)]),
]
DESIGN_LABELS = {"best": "pointer (best)", "control": "encoder-decoder (paper's)",
                 "extended": "phrase (whole language)"}


def _steps(folder: str) -> np.ndarray | None:
    records = load_trials(folder) if os.path.isdir(folder) else []
    return np.array([r["steps"] for r in records], dtype=float) if records else None


def _save(fig, out: str, stem: str, rows: list[str]) -> list[str]:
    paths = []
    for ext in ("png", "pdf"):
        path = os.path.join(out, f"{stem}.{ext}")
        storage.write_with(path, lambda tmp: fig.savefig(tmp, dpi=120))
        paths.append(path)
    storage.write_atomic(os.path.join(out, f"{stem}.csv"), "\n".join(rows) + "\n")
    return paths


def plot_fig3(serial_dir: str, out: str) -> list[str]:
    """Fig. 3a-e: mean training steps per task position, with a band of +-1 std over trials,
    one panel per comparison the paper makes, the best design and the control in each."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(FIG3_PANELS), figsize=(4.2 * len(FIG3_PANELS), 3.6),
                             sharey=True)
    rows = ["panel,setting,position,steps_mean,steps_std,trials"]
    for ax, (key, title, cells) in zip(axes, FIG3_PANELS, strict=True):
        drawn = 0
        for design, style in (("best", "-"), ("control", "--")):
            for (init, feedback, d), color in zip(cells, ("C0", "C3"), strict=True):
                name = f"{design}-{init}-{feedback}-d{d}"
                steps = _steps(os.path.join(serial_dir, name))
                if steps is None:
                    continue
                mean, std = steps.mean(0), steps.std(0)
                x = np.arange(1, len(mean) + 1)
                label = f"{DESIGN_LABELS[design]}, {init if 'pretrain' in title else feedback}"
                ax.plot(x, mean, style, color=color, marker="o", ms=3, label=label)
                ax.fill_between(x, np.maximum(mean - std, 0), mean + std, color=color,
                                alpha=0.15)
                rows += [f"{key},{name},{i + 1},{m:.3f},{s:.3f},{len(steps)}"
                         for i, (m, s) in enumerate(zip(mean, std, strict=True))]
                drawn += 1
        ax.set(title=f"({key}) {title}", xlabel="task position in the series")
        ax.set_yscale("symlog", linthresh=1)
        if drawn:
            ax.legend(fontsize=7)
        else:
            ax.text(0.5, 0.5, "not run in this preset", ha="center", transform=ax.transAxes)
    axes[0].set_ylabel("training steps to solve (mean ± std)")
    fig.tight_layout()
    paths = _save(fig, out, "fig3", rows)
    plt.close(fig)
    return paths


def plot_fig4(difficulty: list[dict], out: str) -> list[str]:
    """Fig. 4: translation difficulty, each task learned alone (logic feedback): the first
    step at which the greedy translation is right (mean ± std over trials) and, hollow, the
    step at which the protocol's checks call it solved; tasks grouped by type."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch


    order = sorted(CONJUNCTIONS, key=lambda t: (TYPES.index(kind_of(t)[1]), t))
    designs = sorted({r["design"] for r in difficulty})
    fig, axes = plt.subplots(1, len(designs), figsize=(7 * len(designs), 3.8), squeeze=False)
    rows = ["design,task,first_right_mean,first_right_std,protocol_mean,unsolved,trials"]
    for ax, design in zip(axes[0], designs, strict=True):
        for i, task in enumerate(order):
            runs = [r for r in difficulty if r["design"] == design and r["task"] == task]
            if not runs:  # a run in pieces: this task has no trial yet
                rows.append(f"{design},{task},,,,0,0")
                continue
            cap = runs[0]["max_steps"]
            first = np.array([cap if r["first_right"] is None else r["first_right"]
                              for r in runs], dtype=float)
            protocol = np.array([cap if r["protocol"] is None else r["protocol"] for r in runs],
                                dtype=float)
            color = f"C{TYPES.index(kind_of(task)[1])}"
            ax.bar(i, first.mean(), yerr=first.std(), color=color, alpha=0.7)
            ax.plot(i, protocol.mean(), "o", mfc="none", color="k", ms=5)
            rows.append(f"{design},{task},{first.mean():.3f},{first.std():.3f},"
                        f"{protocol.mean():.3f},{sum(r['first_right'] is None for r in runs)},"
                        f"{len(runs)}")
        ax.set_xticks(range(len(order)), [" ".join(kind_of(t)) for t in order], rotation=70,
                      fontsize=7)
        ax.set(title=f"{DESIGN_LABELS.get(design, design)}: each task learned alone",
               ylabel="training steps")
    # the long meaning of bars and circles goes in a legend: as a y label it was cut off
    axes[0][0].legend(handles=[Patch(color="0.6", label="first step translated right (±1 std)"),
                               Line2D([], [], marker="o", mfc="none", color="k", ls="none",
                                      label="solved by the checks (mean)")],
                      fontsize=7, loc="center left")
    fig.tight_layout()
    paths = _save(fig, out, "fig4", rows)
    plt.close(fig)
    return paths


def is_reproduce_folder(folder: str) -> bool:
    return os.path.isfile(os.path.join(folder, "metadata.json")) and \
        os.path.isdir(os.path.join(folder, "serial"))


def write_figures(out: str) -> dict[str, list[str]]:
    """Every figure a reproduce folder's results allow, into ``out/figures``; what ``reproduce``
    draws at its end and ``goalgebra plot`` redraws from the files."""
    figures = os.path.join(out, "figures")
    os.makedirs(figures, exist_ok=True)
    serial_dir = os.path.join(out, "serial")
    made = {"fig3": plot_fig3(serial_dir, figures)}
    difficulty = storage.read_jsonl(os.path.join(out, "difficulty.jsonl"))
    if difficulty:
        made["fig4"] = plot_fig4(difficulty, figures)
    best = [os.path.join(serial_dir, name) for name in sorted(os.listdir(serial_dir))
            if name.startswith("best-") and load_trials(os.path.join(serial_dir, name))]
    if best:
        path = os.path.join(figures, "zero_shot.png")
        plot_serial(best, path)
        made["zero_shot"] = [path]
    baseline = os.path.join(out, "baseline")
    if os.path.isdir(baseline) and load_trials(baseline):
        made["fig3f"] = plot_fig3f(out, figures)
    return made


def plot_fig3f(out: str, figures: str) -> list[str]:
    """Fig. 3f: cost per task position of the baseline beside the compositional models (env
    feedback, one distractor), in gradient updates and in environment steps consumed (for a
    translator: the rollouts behind every env reward and every solved check)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = [("baseline", "non-compositional baseline", os.path.join(out, "baseline"))]
    for design in ("best", "control"):
        for init in ("pretrained", "random"):
            runs.append((f"{design}-{init}", f"{DESIGN_LABELS[design]}, {init}",
                         os.path.join(out, "serial", f"{design}-{init}-env-d1")))
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
    rows = ["model,unit,position,mean,std,trials"]
    for k, (name, label, folder) in enumerate(runs):
        records = load_trials(folder) if os.path.isdir(folder) else []
        if not records:
            continue
        for ax, unit in zip(axes, ("updates", "env_steps"), strict=True):
            values = np.array([r[unit] for r in records], dtype=float)
            mean, std = values.mean(0), values.std(0)
            x = np.arange(1, len(mean) + 1)
            ax.plot(x, mean, marker="o", ms=3, color=f"C{k}", label=label)
            ax.fill_between(x, np.maximum(mean - std, 0), mean + std, color=f"C{k}", alpha=0.15)
            rows += [f"{name},{unit},{i + 1},{m:.1f},{s:.1f},{len(values)}"
                     for i, (m, s) in enumerate(zip(mean, std, strict=True))]
    for ax, unit in zip(axes, ("gradient updates", "environment steps consumed"), strict=True):
        ax.set(xlabel="task position in the series", ylabel=f"{unit} per task (mean ± std)",
               title=f"(f) baseline vs compositional: {unit}")
        ax.set_yscale("symlog", linthresh=1)
        ax.xaxis.set_major_locator(matplotlib.ticker.MaxNLocator(integer=True))
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    paths = _save(fig, figures, "fig3f", rows)
    plt.close(fig)
    return paths
