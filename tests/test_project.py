"""The project as a newcomer meets it: its packaging and the README's promises."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def test_the_license_is_an_spdx_string():
    """A TOML table here makes setuptools print ~20 lines of deprecation warnings on every
    install."""
    text = (ROOT / "pyproject.toml").read_text()
    assert re.search(r'^license = "MIT"$', text, re.M), "license as an SPDX string"


def test_the_readme_starts_with_the_two_commands_and_ci_runs_the_second():
    lines = (ROOT / "README.md").read_text().splitlines()
    block = lines[lines.index("```bash") + 1:lines.index("```bash") + 3]
    assert block == ["./setup.sh && .venv/bin/goalgebra reproduce",
                     "./setup.sh --dev && .venv/bin/ruff check . && "
                     ".venv/bin/python -m pytest -q -n 2"]
    assert block[1] in (ROOT / ".ci" / "run").read_text().splitlines()


def test_the_readme_says_when_the_main_jobs_time_was_measured():
    text = " ".join((ROOT / "README.md").read_text().split())
    match = re.search(r"(\d+(?:\.\d+)?) minutes from a fresh clone[^.]*measured "
                      r"(\d{4}-\d{2}-\d{2})", text)
    assert match, "the README states the main job's measured time and its date"


# --- the house: stages as subpackages, imports running one way ----------------------------------

STAGES = {"options": 0, "storage": 0, "core": 1, "values": 2, "translators": 3,
          "experiments": 4, "cli": 5, "__init__": 5}


def _goalgebra_imports(path: Path):
    """(module imported, line, whether the import sits inside a function) for each goalgebra
    import of a source file."""
    import ast

    tree = ast.parse(path.read_text())
    nested = {id(n) for f in ast.walk(tree) if isinstance(f, (ast.FunctionDef, ast.AsyncFunctionDef))
              for n in ast.walk(f) if n is not f}
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("goalgebra"):
            names = [node.module] if node.module != "goalgebra" else \
                [f"goalgebra.{a.name}" for a in node.names]
        elif isinstance(node, ast.Import):
            names = [a.name for a in node.names if a.name.startswith("goalgebra")]
        else:
            continue
        for name in names:
            yield name, node.lineno, id(node) in nested


def _stage(module: str) -> int:
    return STAGES[module.split(".")[1]] if module.count(".") else -1


def test_each_stage_imports_only_the_stages_below_it():
    wrong = []
    for path in sorted((ROOT / "goalgebra").rglob("*.py")):
        here = _stage(".".join(path.relative_to(ROOT).with_suffix("").parts))
        for name, line, _ in _goalgebra_imports(path):
            if name != "goalgebra" and _stage(name) > here:
                wrong.append(f"{path.relative_to(ROOT)}:{line} imports {name}")
    assert not wrong, wrong


def test_no_goalgebra_import_hides_inside_a_function_outside_the_cli():
    """Imports inside functions hide the dependencies between modules; only the CLI defers
    them (each command loads only what it runs, for start-up time)."""
    hidden = [f"{path.relative_to(ROOT)}:{line} {name}"
              for path in sorted((ROOT / "goalgebra").rglob("*.py")) if path.name != "cli.py"
              for name, line, inside in _goalgebra_imports(path) if inside]
    assert not hidden, hidden


def test_the_public_api_is_exported_without_importing_torch():
    import subprocess
    import sys

    script = ("import sys, goalgebra\nassert 'torch' not in sys.modules\n"
              "names = [goalgebra.parse, goalgebra.ComposedPolicy, goalgebra.ExactValues, "
              "goalgebra.PickUpObjEnv, goalgebra.build_translator, goalgebra.load_translator]\n"
              "print(sorted(goalgebra.__all__))")
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                            timeout=120)
    assert result.returncode == 0, result.stderr
    assert "ComposedPolicy" in result.stdout
