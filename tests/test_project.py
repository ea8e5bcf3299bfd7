"""The project as a newcomer meets it: its packaging and the README's promises."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def test_the_license_is_an_spdx_string():
    """A TOML table here makes setuptools print ~20 lines of deprecation warnings on every
    install."""
    text = (ROOT / "pyproject.toml").read_text()
    assert re.search(r'^license = "MIT"$', text, re.M), "license as an SPDX string"


def test_the_readme_starts_with_the_two_commands():
    lines = (ROOT / "README.md").read_text().splitlines()
    block = lines[lines.index("```bash") + 1:lines.index("```bash") + 3]
    assert block == ["./setup.sh && .venv/bin/goalgebra reproduce",
                     "./setup.sh --dev && .venv/bin/ruff check . && .venv/bin/python -m pytest -q"]


def test_the_readme_says_when_the_main_jobs_time_was_measured():
    text = " ".join((ROOT / "README.md").read_text().split())
    match = re.search(r"(\d+(?:\.\d+)?) minutes from a fresh clone[^.]*measured "
                      r"(\d{4}-\d{2}-\d{2})", text)
    assert match, "the README states the main job's measured time and its date"
