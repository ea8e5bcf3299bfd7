"""Files written whole or not at all: versions, appended records, locks, full disks."""

import json
import os
import subprocess
import sys

import pytest

from goalgebra import storage
from goalgebra.storage import CheckpointError


def save(folder, text, meta=None):
    with storage.new_version(folder, meta or {"n": text}) as tmp, \
            open(os.path.join(tmp, "data.txt"), "w") as f:
        f.write(text)


def test_a_version_is_complete_and_replaces_the_last(tmp_path):
    folder = str(tmp_path / "ckpt")
    save(folder, "one")
    save(folder, "two")
    version = storage.read_version(folder)
    assert os.path.basename(version[0]) == "ckpt-000002" and version[1]["meta"] == {"n": "two"}
    with open(storage.verified(version, "data.txt")) as f:
        assert f.read() == "two"
    assert sorted(os.listdir(folder)) == ["ckpt-000002"]


def test_a_failed_save_leaves_the_last_version_as_it_was(tmp_path):
    folder = str(tmp_path / "ckpt")
    save(folder, "one")
    with pytest.raises(RuntimeError, match="boom"), storage.new_version(folder, {}) as tmp:
        with open(os.path.join(tmp, "data.txt"), "w") as f:
            f.write("half")
        raise RuntimeError("boom")
    assert storage.read_version(folder)[1]["meta"] == {"n": "one"}
    assert sorted(os.listdir(folder)) == ["ckpt-000001"]


def test_a_full_disk_is_one_line_and_leaves_nothing_half_written(tmp_path):
    """``ulimit -f`` caps file sizes (Python ignores SIGXFSZ, so the write fails with EFBIG)."""
    folder = str(tmp_path / "ckpt")
    save(folder, "one")
    script = ("import os, sys\nfrom goalgebra import storage\n"
              "try:\n"
              "    with storage.new_version(sys.argv[1], {}) as tmp:\n"
              "        open(os.path.join(tmp, 'big'), 'wb').write(b'x' * 10_000_000)\n"
              "except storage.CheckpointError as e:\n"
              "    print(e); sys.exit(2)\n")
    result = subprocess.run(["bash", "-c", f'ulimit -f 1000; "{sys.executable}" -c "$0" "$1"',
                             script, folder], capture_output=True, text=True, timeout=120)
    assert result.returncode == 2, result.stderr
    assert "cannot write a checkpoint" in result.stdout and "File too large" in result.stdout
    assert sorted(os.listdir(folder)) == ["ckpt-000001"]
    fresh = str(tmp_path / "first")  # a first save that fails leaves no empty folder
    result = subprocess.run(["bash", "-c", f'ulimit -f 1000; "{sys.executable}" -c "$0" "$1"',
                             script, fresh], capture_output=True, text=True, timeout=120)
    assert result.returncode == 2 and not os.path.exists(fresh)


def test_a_modified_file_is_refused(tmp_path):
    folder = str(tmp_path / "ckpt")
    save(folder, "one")
    version = storage.read_version(folder)
    with open(os.path.join(version[0], "data.txt"), "a") as f:
        f.write("!")
    with pytest.raises(CheckpointError, match="does not match its recorded checksum"):
        storage.verified(version, "data.txt")
    with pytest.raises(CheckpointError, match="is missing"):
        storage.verified(version, "other.txt")


def test_a_torn_last_line_is_dropped_with_a_warning_and_appending_goes_on(tmp_path, capsys):
    path = str(tmp_path / "trials.jsonl")
    with open(path, "w") as f:
        f.write(json.dumps({"trial": 0}) + "\n" + '{"trial": 1, "ste')
    assert storage.read_jsonl(path) == [{"trial": 0}]
    assert f"{path} line 2 is incomplete" in capsys.readouterr().err
    storage.append_jsonl(path, {"trial": 1})
    assert storage.read_jsonl(path) == [{"trial": 0}, {"trial": 1}]


def test_a_broken_line_inside_the_file_names_the_file_and_line(tmp_path):
    path = str(tmp_path / "trials.jsonl")
    with open(path, "w") as f:
        f.write('{"trial": 0}\nnot json\n{"trial": 2}\n')
    with pytest.raises(CheckpointError, match=r"trials.jsonl line 2 is corrupt"):
        storage.read_jsonl(path)


def test_append_line_repairs_a_torn_tail_and_writes_the_header_once(tmp_path):
    path = str(tmp_path / "metrics.csv")
    storage.append_line(path, "1,2", header="a,b")
    with open(path, "a") as f:
        f.write("3,")  # a kill mid-line
    storage.append_line(path, "5,6", header="a,b")
    with open(path) as f:
        assert f.read() == "a,b\n1,2\n5,6\n"


def test_a_second_writer_is_refused_naming_the_first(tmp_path):
    folder = str(tmp_path / "out")
    script = ("import sys\nfrom goalgebra import storage\n"
              "try:\n    with storage.locked(sys.argv[1]): pass\n"
              "except storage.CheckpointError as e:\n    print(e); sys.exit(2)\n")
    with storage.locked(folder):
        result = subprocess.run([sys.executable, "-c", script, folder], capture_output=True,
                                text=True, timeout=60)
    assert result.returncode == 2 and f"goalgebra pid {os.getpid()}" in result.stdout
    again = subprocess.run([sys.executable, "-c", script, folder], capture_output=True,
                           text=True, timeout=60)
    assert again.returncode == 0  # released


def test_write_atomic_into_a_missing_folder_is_one_line(tmp_path):
    with pytest.raises(CheckpointError, match="cannot write"):
        storage.write_atomic(str(tmp_path / "no" / "file.json"), "{}")


def test_first_line_names_a_missing_entry_and_cuts_long_messages():
    assert storage.first_line(KeyError("rng")) == "missing entry 'rng'"
    assert storage.first_line(ValueError("one\ntwo")) == "one"
    assert storage.first_line(RuntimeError("")) == "RuntimeError"


@pytest.mark.parametrize("umask", [0o022, 0o002])
def test_files_written_whole_take_the_users_umask(tmp_path, umask):
    """Written through temporary files, outputs still get the mode any new file gets (mkstemp's
    0600 would lock colleagues out of a shared results folder)."""
    old = os.umask(umask)
    try:
        storage.write_atomic(str(tmp_path / "a.csv"), "x\n")
        storage.write_with(str(tmp_path / "b.png"), lambda p: open(p, "wb").close())
        save(str(tmp_path / "ckpt"), "one")
        version = storage.read_version(str(tmp_path / "ckpt"))[0]
    finally:
        os.umask(old)
    for name in ("a.csv", "b.png"):
        assert os.stat(tmp_path / name).st_mode & 0o777 == 0o666 & ~umask
    assert os.stat(version).st_mode & 0o777 == 0o777 & ~umask


def test_a_writer_that_fails_leaves_the_old_file(tmp_path):
    path = str(tmp_path / "fig.png")
    storage.write_atomic(path, "old")

    def broken(tmp):
        with open(tmp, "w") as f:
            f.write("half")
        raise RuntimeError("killed")
    with pytest.raises(RuntimeError):
        storage.write_with(path, broken)
    with open(path) as f:
        assert f.read() == "old" and os.listdir(tmp_path) == ["fig.png"]


def test_the_cpu_is_recorded_with_whether_it_multiplies_bf16_natively(tmp_path):
    info = tmp_path / "cpuinfo"
    for flags, native in (("fpu avx2 fma", False), ("fpu avx512f avx512_bf16", True),
                          ("fpu amx_tile amx_bf16", True)):
        info.write_text(f"processor\t: 0\nmodel name\t: Some CPU\nflags\t\t: {flags}\n\n"
                        "processor\t: 1\nmodel name\t: Other\nflags\t\t: fpu\n")
        assert storage.cpu(str(info)) == {"cpu": "Some CPU", "cpu_bf16": native}
    assert storage.cpu(str(tmp_path / "none")) == {"cpu": None, "cpu_bf16": None}
    assert {"cpu", "cpu_bf16"} <= set(storage.provenance())
