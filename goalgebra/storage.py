"""Files written whole or not at all: versioned checkpoints, folder locks, appended records.

A checkpoint folder holds versions ``ckpt-000001/``, ``ckpt-000002/``, ... Each version is
written under a temporary name and renamed into place once complete (its files, then a
manifest with their SHA-256 and the caller's metadata), so a kill at any instant leaves the
last complete version readable; older versions are removed only after the new one is in place.
Every DQN run, translator and baseline model is saved this way.

Appended records (``trials.jsonl``, ``metrics.csv``) survive a torn last line: it is dropped,
with a warning naming the file and line, and the record is made again.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import socket
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager

MANIFEST = "manifest.json"
VERSION_PREFIX = "ckpt-"


class CheckpointError(RuntimeError):
    """A folder that is missing, incomplete, tampered with, in use, or cannot be written."""


def first_line(error: BaseException) -> str:
    """The first line of an error's message (libraries' messages run to many lines)."""
    if isinstance(error, KeyError) and error.args:  # str() of a KeyError is the bare key
        return f"missing entry {error.args[0]!r}"
    text = str(error).strip()
    return text.splitlines()[0] if text else type(error).__name__


def sha256(path: str) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def tensors_sha256(path: str) -> str:
    """SHA-256 of a safetensors file's tensors (each name, dtype, shape and bytes, in name
    order): equal for equal weights, where the file's own checksum is not (safetensors writes
    its header's metadata in a different order in each process)."""
    import torch
    from safetensors import safe_open

    h = hashlib.sha256()
    with safe_open(path, "pt") as f:
        for name in sorted(f.keys()):
            t = f.get_tensor(name)
            h.update(f"{name} {t.dtype} {list(t.shape)}\n".encode())
            h.update(t.contiguous().reshape(-1).view(torch.uint8).numpy().tobytes())
    return h.hexdigest()


def _fsync_dir(path: str) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _versions(folder: str) -> list[str]:
    """Complete versions, oldest first."""
    names = [n for n in os.listdir(folder) if n.startswith(VERSION_PREFIX)
             and n[len(VERSION_PREFIX):].isdigit()] if os.path.isdir(folder) else []
    return sorted(names, key=lambda n: int(n[len(VERSION_PREFIX):]))


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _temporary(folder: str, suffix: str = "", directory: bool = False) -> str:
    """A new file (or folder) in ``folder`` to write and rename into place, with the mode the
    user's umask gives a new file (mkstemp's 0600 would keep colleagues out of a results
    folder)."""
    if directory:
        path = tempfile.mkdtemp(prefix=".partial-", dir=folder)
    else:
        fd, path = tempfile.mkstemp(prefix=".partial-", suffix=suffix, dir=folder)
        os.close(fd)
    os.chmod(path, (0o777 if directory else 0o666) & ~_umask())
    return path


@contextmanager
def new_version(folder: str, meta: dict) -> Iterator[str]:
    """Yield an empty folder to write a version's files into; on leaving, record their
    checksums and ``meta`` in its manifest and rename it into place. Any failure (a full
    disk, a kill) leaves the previous version as it was."""
    try:
        os.makedirs(folder, exist_ok=True)
        tmp = _temporary(folder, directory=True)
    except OSError as error:
        raise CheckpointError(f"cannot write in {folder}: {error.strerror or error}") from None
    try:
        yield tmp
        files = {}
        for name in sorted(os.listdir(tmp)):
            path = os.path.join(tmp, name)
            with open(path, "rb+") as f:
                os.fsync(f.fileno())
            files[name] = sha256(path)
        with open(os.path.join(tmp, MANIFEST), "w") as f:
            json.dump({"files": files, "meta": meta}, f, indent=1)
            f.flush()
            os.fsync(f.fileno())
        _fsync_dir(tmp)
        done = _versions(folder)
        number = int(done[-1][len(VERSION_PREFIX):]) + 1 if done else 1
        os.rename(tmp, os.path.join(folder, f"{VERSION_PREFIX}{number:06d}"))
        _fsync_dir(folder)
    except BaseException as error:
        shutil.rmtree(tmp, ignore_errors=True)
        if not os.listdir(folder):  # a first save that failed leaves no empty folder behind
            os.rmdir(folder)
        if isinstance(error, OSError) or type(error).__name__ == "SafetensorError":
            raise CheckpointError(f"cannot write a checkpoint in {folder}: "
                                  f"{getattr(error, 'strerror', None) or first_line(error)}"
                                  ) from None
        raise
    for name in _versions(folder)[:-1] + [n for n in os.listdir(folder)
                                          if n.startswith(".partial-")]:
        shutil.rmtree(os.path.join(folder, name), ignore_errors=True)


PROVENANCE_PACKAGES = ("goalgebra", "torch", "numpy", "gymnasium", "minigrid", "transformers")


def provenance() -> dict:
    """What a saved run was made with: the packages whose versions can move its numbers, the
    interpreter, the machine and torch's thread count (read from package metadata, so nothing
    heavy is imported for it)."""
    import platform
    from importlib.metadata import PackageNotFoundError, version

    def installed(name: str) -> str | None:
        try:
            return version(name)
        except PackageNotFoundError:
            return None
    torch = sys.modules.get("torch")
    return {"python": platform.python_version(), "machine": platform.platform(),
            "cpus": os.cpu_count(), **cpu(), **{name: installed(name) for name in
                                                 PROVENANCE_PACKAGES},
            "torch_threads": torch.get_num_threads() if torch else None}


def cpu(cpuinfo: str = "/proc/cpuinfo") -> dict:
    """The CPU's model and whether it has native bfloat16 (AVX512-BF16 or AMX), which decides
    a training step's default precision and its speed (Linux; elsewhere unknown: None)."""
    try:
        with open(cpuinfo) as f:
            fields = dict(line.split(":", 1) for line in f.read().split("\n\n")[0].splitlines()
                          if ":" in line)
    except OSError:
        return {"cpu": None, "cpu_bf16": None}
    fields = {k.strip(): v.strip() for k, v in fields.items()}
    flags = set(fields.get("flags", "").split())
    return {"cpu": fields.get("model name"), "cpu_bf16": bool(flags & {"avx512_bf16", "amx_tile"})}


def has_version(folder: str) -> bool:
    return bool(_versions(folder))


def read_version(folder: str, what: str = "checkpoint") -> tuple[str, dict]:
    """(path of the newest complete version, its metadata); CheckpointError if there is none
    or its manifest is unreadable. Files are checked with ``verified``."""
    if not os.path.isdir(folder):
        raise CheckpointError(f"{folder} does not exist")
    versions = _versions(folder)
    if not versions:
        raise CheckpointError(f"{folder} holds no saved {what}")
    path = os.path.join(folder, versions[-1])
    manifest = read_json(os.path.join(path, MANIFEST))
    if not (isinstance(manifest, dict) and isinstance(manifest.get("files"), dict)
            and isinstance(manifest.get("meta"), dict)):
        raise CheckpointError(f"{path}/{MANIFEST} is corrupt: not a goalgebra manifest")
    return path, manifest


def verified(version: tuple[str, dict], name: str) -> str:
    """The path of one file of a version, after checking it against the manifest."""
    path, manifest = version
    file = os.path.join(path, name)
    if name not in manifest["files"] or not os.path.exists(file):
        raise CheckpointError(f"{file} is missing")
    if sha256(file) != manifest["files"][name]:
        raise CheckpointError(f"{file} does not match its recorded checksum (truncated or "
                              "modified)")
    return file


def read_json(path: str):
    try:
        with open(path, encoding="utf-8") as f:
            return json.load(f)
    except FileNotFoundError:
        raise CheckpointError(f"{path} is missing") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise CheckpointError(f"{path} is corrupt: {first_line(error)}") from None


def write_with(path: str, write: Callable[[str], None]) -> None:
    """``write(tmp)`` writes the whole file at a temporary path beside ``path``, which is then
    renamed over ``path``: a kill at any instant leaves the old file or the new one. The
    suffix is kept, for writers that choose the format by it (matplotlib, imageio)."""
    folder = os.path.dirname(os.path.abspath(path))
    try:
        tmp = _temporary(folder, suffix=os.path.splitext(path)[1])
    except OSError as error:
        raise CheckpointError(f"cannot write {path}: {error.strerror or error}") from None
    try:
        write(tmp)
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as error:
        if os.path.exists(tmp):
            os.unlink(tmp)
        if isinstance(error, OSError):
            raise CheckpointError(f"cannot write {path}: {error.strerror or error}") from None
        raise


def write_atomic(path: str, text: str) -> None:
    """Write a whole text file under a temporary name, then rename it over ``path``."""
    def write(tmp: str) -> None:
        with open(tmp, "w", encoding="utf-8") as f:
            f.write(text)
    write_with(path, write)


def write_gif(path: str, frames: list, seconds_per_frame: float = 0.3) -> None:
    """An animated GIF of ``frames`` (``[H, W, 3]`` arrays), written whole."""
    import imageio.v2 as imageio  # only the commands that write a GIF pay for it

    write_with(path, lambda tmp: imageio.mimsave(tmp, frames, duration=seconds_per_frame,
                                                 loop=0))


def write_json(path: str, data) -> None:
    write_atomic(path, json.dumps(data, indent=2) + "\n")


# --- appended records ------------------------------------------------------------------------


def _torn_tail(path: str) -> tuple[int, int] | None:
    """(length up to the last newline, number of the unfinished last line), or None when the
    last line is whole."""
    with open(path, "rb") as f:
        data = f.read()
    if not data or data.endswith(b"\n"):
        return None
    return data.rfind(b"\n") + 1, data.count(b"\n") + 1


def _drop_tail(path: str, torn: tuple[int, int]) -> None:
    keep, line = torn
    print(f"goalgebra: warning: {path} line {line} is incomplete (an interrupted write); "
          "dropped, its record will be made again", file=sys.stderr)
    with open(path, "rb+") as f:
        f.truncate(keep)


def read_jsonl(path: str) -> list[dict]:
    """The records of a JSON-lines file; an unfinished last line is dropped with a warning,
    a broken line elsewhere is a CheckpointError naming the file and line."""
    if not os.path.exists(path):
        return []
    torn = _torn_tail(path)
    records = []
    with open(path, "rb") as f:
        lines = f.read().split(b"\n")
    for number, raw in enumerate(lines, 1):
        if not raw.strip():
            continue
        try:
            record = json.loads(raw)
            if not isinstance(record, dict):
                raise ValueError("not a record")
        except (ValueError, UnicodeDecodeError) as error:
            if torn is not None and number == len(lines):
                _drop_tail(path, torn)
                break
            raise CheckpointError(f"{path} line {number} is corrupt: {first_line(error)}"
                                  ) from None
        records.append(record)
    return records


def append_line(path: str, line: str, header: str | None = None) -> None:
    """Append one line (and flush it to disk); a torn last line is dropped first, and a new
    file starts with ``header``."""
    try:
        if os.path.exists(path):
            torn = _torn_tail(path)
            if torn is not None:
                _drop_tail(path, torn)
        new = not os.path.exists(path) or os.path.getsize(path) == 0
        with open(path, "a", encoding="utf-8") as f:
            f.write((header + "\n" if new and header else "") + line + "\n")
            f.flush()
            os.fsync(f.fileno())
    except OSError as error:
        raise CheckpointError(f"cannot write {path}: {error.strerror or error}") from None


def append_jsonl(path: str, record: dict) -> None:
    append_line(path, json.dumps(record))


# --- locks -----------------------------------------------------------------------------------


@contextmanager
def locked(folder: str) -> Iterator[None]:
    """Hold ``folder`` for one writer; a second is refused with one line naming the first."""
    from filelock import FileLock, Timeout

    try:
        os.makedirs(folder, exist_ok=True)
    except OSError as error:
        raise CheckpointError(f"cannot write in {folder}: {error.strerror or error}") from None
    lock = FileLock(os.path.join(folder, ".lock"))
    owner = os.path.join(folder, ".lock-owner")
    try:
        lock.acquire(timeout=0)
    except Timeout:
        try:
            with open(owner) as f:
                holder = f.read().strip()
        except OSError:
            holder = "another process"
        raise CheckpointError(f"{folder} is in use by {holder}; wait for it to finish or "
                              "choose another folder") from None
    try:
        with open(owner, "w") as f:
            f.write(f"goalgebra pid {os.getpid()} on {socket.gethostname()}, since "
                    f"{time.strftime('%Y-%m-%d %H:%M:%S')}")
        yield
    finally:
        lock.release()


# --- torch state as flat tensors (for safetensors) ------------------------------------------------


def optimizer_tensors(optimizer, prefix: str) -> dict:
    """An optimizer's per-parameter state as ``{prefix.param.key: tensor}``."""
    import torch

    return {f"{prefix}.{i}.{k}": torch.as_tensor(v).clone()
            for i, state in optimizer.state_dict()["state"].items() for k, v in state.items()}


def load_optimizer(optimizer, tensors: dict, prefix: str) -> None:
    """The inverse of ``optimizer_tensors`` (the hyperparameters stay as constructed)."""
    state: dict[int, dict] = {}
    for key, value in tensors.items():
        if key.startswith(prefix + "."):
            i, k = key[len(prefix) + 1:].split(".", 1)
            state.setdefault(int(i), {})[k] = value
    optimizer.load_state_dict({**optimizer.state_dict(), "state": state})


def module_tensors(module, prefix: str) -> dict:
    return {f"{prefix}.{k}": v.detach().cpu().contiguous()
            for k, v in module.state_dict().items()}


def load_module(module, tensors: dict, prefix: str) -> None:
    """A module's weights from ``module_tensors``'s; CheckpointError for non-finite ones."""
    import torch

    weights = {k[len(prefix) + 1:]: v for k, v in tensors.items() if k.startswith(prefix + ".")}
    bad = next((k for k, v in weights.items() if v.is_floating_point()
                and not torch.isfinite(v).all()), None)
    if bad is not None:
        raise CheckpointError(f"non-finite weights ({prefix}.{bad})")
    module.load_state_dict(weights)
