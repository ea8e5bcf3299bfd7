import contextlib
import io
import json
import os
import subprocess
import sys

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from goalgebra.cli import keep_freed_memory, main


def run(*args):
    return subprocess.run([sys.executable, "-m", "goalgebra.cli", *args], capture_output=True,
                          text=True, timeout=120)


def test_parse_prints_canonical_form_and_goals(capsys):
    assert main(["parse", "pickup_red and not pickup_ball and not pickup_key", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["canonical"] == "pickup_red and not pickup_ball and not pickup_key"
    assert out["normal_form"] == "pickup_red and pickup_box"
    assert out["goals"] == ["red box"]


def test_evaluate_json_schema():
    result = run("evaluate", "--policy", "exact", "--tasks", "pickup_ball or pickup_red",
                 "--distractors", "4", "--episodes", "30", "--seed", "1", "--json")
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    assert set(report) == {"tasks", "mean_success"}
    task = report["tasks"]["pickup_ball or pickup_red"]
    assert set(task) == {"success", "episodes", "mean_steps"}
    assert task["episodes"] == 30 and task["success"] == 1.0 and report["mean_success"] == 1.0


def test_follow_acts_and_writes_a_gif(tmp_path):
    gif = tmp_path / "episode.gif"
    result = run("follow", "pick up a ball that is not red", "--grammar-parser", "--distractors",
                 "4", "--gif", str(gif))
    assert result.returncode == 0, result.stderr
    assert "expression: pickup_ball and not pickup_red" in result.stdout
    assert "success" in result.stdout
    assert gif.read_bytes()[:6] == b"GIF89a"


@pytest.mark.parametrize("args, message", [
    (["parse", "pickup_red and"], "ends too early"),
    (["parse", "pickup_red and pickup_blue"], "accepts no object"),
    (["evaluate", "--tasks", "pickup_pink"], "unknown primitive 'pickup_pink'"),
    (["evaluate", "--episodes", "0"], "must be at least 1"),
    (["evaluate", "--distractors", "many"], "not a whole number"),
    (["evaluate", "--distractors", "40"], "do not fit"),
    (["evaluate", "--policy", "magic"], "invalid choice"),
    (["follow", "pick up the pink ball", "--grammar-parser"], "unknown word 'pink'"),
    (["follow", "", "--grammar-parser"], "empty mission"),
    (["follow", "pick up the red ball", "--gif", "/no/such/folder/x.gif"], "does not exist"),
    (["follow", "pick up the red ball", "--model", "/no/such/model"], "no translator in"),
    (["reproduce", "--time-limit", "2 days"], "'2 days' is not a duration"),
    (["frobnicate"], "invalid choice"),
    ([], "required"),
])
def test_bad_input_gets_one_line_and_exit_2(args, message, capsys):
    assert main(args) == 2  # in this process: an uncaught error would fail the test
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], lines


def test_durations_read_as_seconds():
    from goalgebra.cli import duration

    assert [duration(t) for t in ("5400", "90m", "2.5h", "30s", " 1h ")] == \
        [5400.0, 5400.0, 9000.0, 30.0, 3600.0]


@settings(max_examples=60)
@given(st.text(max_size=40))
def test_fuzz_cli_parse_never_crashes(text):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(["parse", text])
    assert code in (0, 2)
    if code == 2:
        assert len(err.getvalue().strip().splitlines()) == 1


def test_every_option_of_every_command_has_help_text():
    import argparse

    from goalgebra.cli import build_parser

    parser = build_parser()
    assert "compos" in parser.description  # the top-level help says what the command does
    commands = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    missing = [f"{name} {action.option_strings or action.dest}"
               for name, sub in commands.choices.items() for action in sub._actions
               if not isinstance(action, argparse._HelpAction) and not action.help]
    assert not missing, missing
    assert all(action.help for action in commands._choices_actions)


def test_follow_and_translate_import_no_training_code():
    script = ("import sys, io, contextlib\nfrom goalgebra.cli import main\n"
              "with contextlib.redirect_stdout(io.StringIO()):\n"
              "    main(['follow', 'pick up the red ball', '--grammar-parser'])\n"
              "    main(['translate', 'pick up the red ball', '--model', '/no/such'])\n"
              "print(' '.join(m for m in sys.modules if m.startswith('goalgebra')))\n")
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                            timeout=120)
    loaded = set(result.stdout.split())
    assert "goalgebra.values.compose" in loaded and "goalgebra.translators.reading" in loaded
    assert not loaded & {"goalgebra.translators.finetune", "goalgebra.values.dqn", "goalgebra.experiments.serial",
                         "goalgebra.experiments.reproduce", "goalgebra.experiments.baseline"}, loaded


def test_parse_help_and_refusals_import_no_torch():
    """Start-up: torch alone takes ~1.6 s to import; a command that needs no model must not
    pay it."""
    script = ("import sys, io, contextlib\nfrom goalgebra.cli import main\n"
              "with contextlib.redirect_stdout(io.StringIO()), "
              "contextlib.redirect_stderr(io.StringIO()):\n"
              "    main(['parse', 'pickup_red and not pickup_ball'])\n"
              "    main(['parse', 'pickup_red and'])\n"
              "    main(['evaluate', '--episodes', '0'])\n"
              "    try:\n        main(['--help'])\n    except SystemExit:\n        pass\n"
              "print(sorted(m for m in ('torch', 'transformers') if m in sys.modules))\n")
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                            timeout=120)
    assert result.stdout.strip() == "[]", result.stdout + result.stderr
    light = script.replace("    main(['evaluate', '--episodes', '0'])\n", "").replace(
        "('torch', 'transformers')", "('torch', 'gymnasium')")
    result = subprocess.run([sys.executable, "-c", light], capture_output=True, text=True,
                            timeout=120)
    assert result.stdout.strip() == "[]", result.stdout + result.stderr  # nor gymnasium


MMAPPED_AFTER_MALLOC = """
import ctypes, sys
class Info(ctypes.Structure):  # glibc's struct mallinfo2: ten size_t fields
    _fields_ = [(n, ctypes.c_size_t) for n in ("arena ordblks smblks hblks hblkhd usmblks "
                                               "fsmblks uordblks fordblks keepcost").split()]
libc = ctypes.CDLL("libc.so.6")
libc.mallinfo2.restype, libc.malloc.restype = Info, ctypes.c_void_p
if sys.argv[1] == "kept":
    from goalgebra.cli import keep_freed_memory
    keep_freed_memory()
block = libc.malloc(64 << 20)  # a 64 MB block: over glibc's 32 MB mmap threshold
print(libc.mallinfo2().hblkhd)
"""


def test_the_command_keeps_large_freed_blocks_in_the_heap_and_a_set_value_stands(monkeypatch):
    import ctypes

    try:
        assert ctypes.CDLL("libc.so.6").mallinfo2 is not None
    except (OSError, AttributeError):
        pytest.skip("not glibc >= 2.33")
    env = {k: v for k, v in os.environ.items() if not k.startswith("MALLOC_")}

    def mmapped(mode: str) -> int:
        out = subprocess.run([sys.executable, "-c", MMAPPED_AFTER_MALLOC, mode], env=env,
                             capture_output=True, text=True, check=True).stdout
        return int(out)
    assert mmapped("default") >= 64 << 20  # glibc's default: mapped alone, unmapped when freed
    assert mmapped("kept") < 64 << 20  # from the heap, where a freed block stays for reuse
    monkeypatch.setenv("MALLOC_MMAP_THRESHOLD_", "1000000")
    monkeypatch.delenv("MALLOC_TRIM_THRESHOLD_", raising=False)
    keep_freed_memory()
    assert os.environ["MALLOC_MMAP_THRESHOLD_"] == "1000000"  # the user's own value stands
    assert os.environ["MALLOC_TRIM_THRESHOLD_"] == str(512 << 20)  # inherited by children
