"""Figures of serial runs, from their trials."""

import json

import pytest

from tests.conftest import cli, one_line_error
from tests.test_records import record


def test_plot_draws_a_run_and_writes_the_numbers_behind_it(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    records = [record(0, [10, 0]), record(1, [20, 4])]
    for r in records:
        r["other_wordings"] = [[False] * 54, [True] * 54, [True] * 54]
        r["synonyms"] = [[False] * 14, [True] * 7 + [False] * 7, [True] * 14]
    (run / "trials.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
    result = cli("plot", str(run), "--out", str(tmp_path / "figure.png"))
    assert result.returncode == 0, result.stderr
    assert (tmp_path / "figure.png").read_bytes()[:4] == b"\x89PNG"
    rows = [r.split(",") for r in (tmp_path / "figure.csv").read_text().splitlines()]
    assert rows[0][4] == "synonyms_mean" and len(rows) == 1 + 3  # before, after 1, after 2
    assert rows[2][2] == "1.0000" and rows[2][4] == "0.5000" and rows[2][5] == "15.00"
    assert rows[3][5] == "2.00"


def test_plot_refuses_a_folder_without_trials(tmp_path):
    one_line_error(cli("plot", str(tmp_path)), "no finished trial")


def test_plot_of_a_folder_whose_only_trial_is_torn_says_so(tmp_path):
    (tmp_path / "trials.jsonl").write_text('{"trial": 0, "steps": [1')  # a full disk's cut
    result = cli("plot", str(tmp_path))
    warning, error = result.stderr.strip().splitlines()  # the dropped line, then the refusal
    assert result.returncode == 2 and "line 1 is incomplete" in warning
    assert error.endswith("holds no finished trial")


@pytest.mark.slow
def test_plot_redraws_a_reproduce_folders_figures_and_report_from_its_files(tmp_path):
    """A quick run's records (tests/data), its figures, table and report deleted: plot
    draws them again as reproduce did, and leaves the run's metadata as it was."""
    import shutil
    from pathlib import Path

    kept = Path(__file__).parent / "data" / "reproduce-quick"
    run = tmp_path / "reproduce"
    shutil.copytree(kept, run, ignore=shutil.ignore_patterns("figures", "REPORT.md",
                                                             "table.csv"))
    result = cli("plot", str(run))
    assert result.returncode == 0, result.stderr
    assert (run / "REPORT.md").read_text() == (kept / "REPORT.md").read_text()
    table = (run / "table.csv").read_text().replace(str(run), "runs/reproduce")  # its folders
    assert table == (kept / "table.csv").read_text()
    assert (run / "metadata.json").read_bytes() == (kept / "metadata.json").read_bytes()
    for name in ("fig3", "fig3f", "fig4"):
        for ext in ("png", "pdf", "csv"):
            assert (run / "figures" / f"{name}.{ext}").stat().st_size > 0
    assert (run / "figures" / "zero_shot.png").read_bytes()[:4] == b"\x89PNG"
    fig4 = (run / "figures" / "fig4.csv").read_text().splitlines()
    assert len(fig4) == 1 + 2 * 18  # a row per design and task
    assert fig4 == (kept / "figures" / "fig4.csv").read_text().splitlines()  # as reproduce drew


def test_plot_of_a_reproduce_folder_without_its_preset_says_so(tmp_path):
    (tmp_path / "serial").mkdir()
    (tmp_path / "metadata.json").write_text('{"goalgebra": "0.1.0"}')  # no preset saved
    one_line_error(cli("plot", str(tmp_path)), "metadata.json's preset is not a settings object")


def test_fig4_of_a_run_in_pieces_leaves_the_tasks_without_trials_blank(tmp_path):
    """One task's trials so far (the paper preset runs in pieces): no mean of nothing, no
    numpy warning; the other 17 rows say 0 trials."""
    import warnings

    from goalgebra.experiments.plots import plot_fig4

    done = [{"design": "paper", "task": "pickup_red and pickup_box", "trial": t,
             "first_right": first, "protocol": protocol, "max_steps": 300}
            for t, (first, protocol) in enumerate([(12, 100), (None, None)])]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        plot_fig4(done, str(tmp_path))
    rows = [r.split(",") for r in (tmp_path / "fig4.csv").read_text().splitlines()[1:]]
    assert len(rows) == 18
    (kept,) = [r for r in rows if r[1] == "pickup_red and pickup_box"]
    assert kept[2:] == ["156.000", "144.000", "200.000", "1", "2"]  # (12+300)/2, std 144
    assert sum(r[2:] == ["", "", "", "0", "0"] for r in rows) == 17
