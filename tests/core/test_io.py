"""squeeze_jax.core.io: atomic writes, durable JSON-lines appends and resumable shards."""

from __future__ import annotations

import json
import os
import stat

import numpy as np
import pytest

from squeeze_jax.core import io


def test_writes_replace_the_file_whole_and_leave_no_temporary(tmp_path):
    p = tmp_path / "report.json"
    io.write_json(p, {"a": 1, "b": [1.5, float("nan")]})
    assert p.read_text() == '{\n  "a": 1,\n  "b": [\n    1.5,\n    NaN\n  ]\n}\n'
    io.write_text(p, "second")
    io.write_bytes(p, b"third")
    assert p.read_bytes() == b"third" and os.listdir(tmp_path) == ["report.json"]
    assert stat.S_IMODE(p.stat().st_mode) == 0o644


def test_a_failed_write_keeps_the_old_file(tmp_path, monkeypatch):
    p = tmp_path / "policy.msgpack"
    io.write_bytes(p, b"old")

    def broken_fsync(fd):
        raise OSError("disk full")

    monkeypatch.setattr(os, "fsync", broken_fsync)
    with pytest.raises(OSError, match="disk full"):
        io.write_bytes(p, b"new")
    assert p.read_bytes() == b"old" and os.listdir(tmp_path) == ["policy.msgpack"]


@pytest.mark.parametrize("compressed", [False, True])
def test_npz_round_trip(tmp_path, compressed):
    arrays = {"q": np.arange(12.0).reshape(2, 6), "valid": np.array([True, False])}
    io.write_npz(tmp_path / "s.npz", arrays, compressed=compressed)
    with np.load(tmp_path / "s.npz") as z:
        assert sorted(z.files) == ["q", "valid"]
        np.testing.assert_array_equal(z["q"], arrays["q"])
        np.testing.assert_array_equal(z["valid"], arrays["valid"])


def test_jsonl_appends_and_a_torn_last_line_is_returned_apart(tmp_path):
    p = tmp_path / "log.jsonl"
    assert io.read_jsonl(p) == ([], b"")
    io.append_jsonl(p, {"step": 1})
    io.append_jsonl(p, {"step": 2, "x": float("inf")})
    io.append_bytes(p, b'{"step": 3, "lo')  # a kill mid-append
    records, torn = io.read_jsonl(p)
    assert records == [(1, {"step": 1}), (2, {"step": 2, "x": float("inf")})]
    assert torn == b'{"step": 3, "lo'


@pytest.mark.parametrize(
    "line, message", [(b"not json\n", "line 2: not JSON"), (b"[1, 2]\n", "line 2: a JSON object")]
)
def test_a_bad_complete_line_is_named(tmp_path, line, message):
    p = tmp_path / "steps.jsonl"
    p.write_bytes(json.dumps({"ok": 1}).encode() + b"\n" + line)
    with pytest.raises(io.JsonlError, match=message):
        io.read_jsonl(p)


def test_shard_set_resumes_and_cleans(tmp_path):
    shards = io.ShardSet(tmp_path / "train")
    for i in (0, 2):
        shards.write(i, {"seed": np.array([i])})
    (tmp_path / "train" / ".shard_001.npz.tmp-77").write_bytes(b"torn")  # an interrupted write
    shards.write(5, {"seed": np.array([5])})  # of a bigger earlier run
    assert shards.todo(3) == [1]

    def same_seed(path, i):
        with np.load(path) as z:
            return int(z["seed"][0]) == i * 10  # shard 0 passes, shard 2 does not

    assert shards.todo(3, same_seed) == [1, 2]
    shards.clean(3)
    assert sorted(os.listdir(tmp_path / "train")) == ["shard_000.npz", "shard_002.npz"]
    assert shards.path(7).name == "shard_007.npz"


def _square(x):
    return x * x


def test_map_tasks_in_process_and_through_a_local_runner():
    assert sorted(io.map_tasks(_square, [1, 2, 3])) == [1, 4, 9]
    seen = []
    out = list(io.map_tasks(_square, [4, 5], local=lambda ts: (seen.append(t) or -t for t in ts)))
    assert out == [-4, -5] and seen == [4, 5]


@pytest.mark.slow
def test_map_tasks_in_spawned_workers():
    assert sorted(io.map_tasks(_square, range(4), workers=2)) == [0, 1, 4, 9]
