"""Files that survive a kill: atomic writes, durable JSON-lines appends, resumable shards.

Every file the library writes goes through here, so that an interrupted run loses nothing
already saved and never leaves half a file where a reader looks:

- ``write_bytes`` / ``write_text`` / ``write_json`` / ``write_npz``: the new content is
  written to a temporary file in the same folder, fsynced, then renamed over the target
  (``os.replace`` is atomic on POSIX and Windows): a reader sees the old file or the new
  one, never a mix.
- ``append_jsonl`` / ``append_bytes``: one record appended and fsynced before returning;
  ``read_jsonl`` reads the complete lines back and returns a torn last line (a kill
  mid-append) apart, so the caller decides what to do with it.
- ``ShardSet``: a folder of numbered shard files written one by one; a rerun keeps the
  shards that pass the caller's check and writes only the rest. ``map_tasks`` runs the
  shards' work in this process or in spawned worker processes.

Example::

    from pathlib import Path
    from squeeze_jax.core import io

    out = Path("run"); out.mkdir(exist_ok=True)
    io.write_json(out / "config.json", {"seed": 0})
    io.append_jsonl(out / "log.jsonl", {"step": 1, "loss": 0.5})
    records, torn = io.read_jsonl(out / "log.jsonl")   # [(1, {...})], b""
"""

from __future__ import annotations

import io as _bytes_io
import json
import multiprocessing
import os
import re
import tempfile
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = [
    "write_bytes",
    "write_text",
    "write_json",
    "write_npz",
    "append_bytes",
    "append_jsonl",
    "read_jsonl",
    "JsonlError",
    "ShardSet",
    "map_tasks",
]


class JsonlError(ValueError):
    """A complete line of a JSON-lines file that is not a JSON object."""


def write_bytes(path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (readers see the old or the new file, never
    half of one) and durably (fsynced before the rename). The file is made 0644 (a
    temporary file is 0600), since run files are for people to open. Returns ``path``."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def write_text(path, text: str) -> Path:
    """``write_bytes`` of ``text`` encoded as UTF-8."""
    return write_bytes(path, text.encode())


def write_json(path, obj, *, indent: int | None = 2, allow_nan: bool = True) -> Path:
    """``obj`` as JSON (``indent`` 2 and a final newline by default), written atomically."""
    return write_text(path, json.dumps(obj, indent=indent, allow_nan=allow_nan) + "\n")


def write_npz(path, arrays: dict, *, compressed: bool = False) -> Path:
    """``arrays`` as an ``.npz`` archive (``np.savez`` or, with ``compressed``,
    ``np.savez_compressed``), written atomically."""
    buf = _bytes_io.BytesIO()
    (np.savez_compressed if compressed else np.savez)(buf, **arrays)
    return write_bytes(path, buf.getvalue())


def append_bytes(path, data: bytes) -> None:
    """Append ``data`` to ``path`` and fsync before returning."""
    with open(path, "ab") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())


def append_jsonl(path, record: dict, *, allow_nan: bool = True) -> None:
    """Append ``record`` as one JSON line and make it durable before returning."""
    append_bytes(path, (json.dumps(record, allow_nan=allow_nan) + "\n").encode())


def read_jsonl(path) -> tuple[list[tuple[int, dict]], bytes]:
    """``(line number, record)`` of every complete line of ``path`` (none if it does not
    exist), and the torn tail: the bytes after the last newline, a line a kill cut short.
    Blank lines are skipped; a complete line that is not a JSON object raises
    ``JsonlError`` naming the file and line."""
    path = Path(path)
    if not path.exists():
        return [], b""
    raw = path.read_bytes()
    end = raw.rfind(b"\n") + 1
    out = []
    for i, line in enumerate(raw[:end].split(b"\n")[:-1]):
        if not line.strip():
            continue
        try:
            r = json.loads(line)
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise JsonlError(f"{path}: line {i + 1}: not JSON ({e})") from None
        if not isinstance(r, dict):
            s = repr(r)
            s = s if len(s) <= 60 else s[:57] + "..."
            raise JsonlError(f"{path}: line {i + 1}: a JSON object, got {s}")
        out.append((i + 1, r))
    return out, raw[end:]


@dataclass(frozen=True)
class ShardSet:
    """Numbered shard files ``folder/shard_000.npz``, ... written one at a time, so that a
    run killed half-way keeps what it wrote and a rerun writes only the rest.

    ``todo(n, ok)`` lists the indices in ``range(n)`` whose file is missing or fails the
    caller's check ``ok(path, i)`` (the check decides what "the same shard" means: the same
    inputs, seeds, settings); ``clean(n)`` removes the temporary files of interrupted
    writes and shards beyond ``n`` (of a bigger earlier run)."""

    folder: Path
    prefix: str = "shard_"
    suffix: str = ".npz"
    digits: int = 3

    def path(self, i: int) -> Path:
        return Path(self.folder) / f"{self.prefix}{i:0{self.digits}d}{self.suffix}"

    def clean(self, n: int) -> None:
        folder = Path(self.folder)
        if not folder.is_dir():
            return
        shard = re.compile(rf"{re.escape(self.prefix)}\d+{re.escape(self.suffix)}")
        torn = re.compile(rf"\.{shard.pattern}(\..*)?")  # a temporary file of write_npz
        keep = {self.path(i).name for i in range(n)}
        for f in folder.iterdir():
            if torn.fullmatch(f.name) or (shard.fullmatch(f.name) and f.name not in keep):
                f.unlink()

    def todo(self, n: int, ok: Callable[[Path, int], bool] | None = None) -> list[int]:
        return [
            i
            for i in range(n)
            if not self.path(i).exists() or (ok is not None and not ok(self.path(i), i))
        ]

    def write(self, i: int, arrays: dict, *, compressed: bool = False) -> Path:
        Path(self.folder).mkdir(parents=True, exist_ok=True)
        return write_npz(self.path(i), arrays, compressed=compressed)


def map_tasks(
    fn: Callable,
    tasks: Iterable,
    *,
    workers: int = 1,
    initializer: Callable | None = None,
    initargs: tuple = (),
    local: Callable[[list], Iterator] | None = None,
) -> Iterator:
    """Results of ``fn(task)`` for every task, in completion order.

    With ``workers`` > 1 and more than one task, ``fn`` runs in that many spawned worker
    processes (``fn`` and ``initializer`` must be importable module-level functions; a
    spawned worker starts from a clean interpreter, so JAX and renderers are not forked);
    otherwise in this process, through ``local(tasks)`` if given (for work that holds a
    resource across tasks, such as a renderer) or ``fn`` task by task."""
    tasks = list(tasks)
    if workers > 1 and len(tasks) > 1:
        ctx = multiprocessing.get_context("spawn")
        with ctx.Pool(min(workers, len(tasks)), initializer, initargs) as pool:
            yield from pool.imap_unordered(fn, tasks)
    elif local is not None:
        yield from local(tasks)
    else:
        if initializer is not None and tasks:
            initializer(*initargs)
        for t in tasks:
            yield fn(t)
