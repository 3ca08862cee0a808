"""Recordings survive crashes: torn tails and corrupted middles read everything else."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import msgpack
import numpy as np
import pytest

from mbotd import messages as m
from mbotd.io.recording import (
    FORMAT_VERSION,
    MAGIC,
    RecordingError,
    RecordingReader,
    RecordingWriter,
    append_frame_record,
    encode_record,
    enforce_quota,
    recording_path,
    summarize,
)


def odom(i: int) -> m.Odometry:
    return m.Odometry(i * 20_000_000, i, i * 0.01, 0.0, 0.0, 0.0, 0.0)


def write(path: Path, n: int) -> None:
    w = RecordingWriter(path, {"command": "test", "seed": 1})
    for i in range(n):
        w.write(odom(i).t, "odom", odom(i))
    w.close()


def test_round_trip_and_filters(tmp_path: Path) -> None:
    p = tmp_path / "a.msgpack"
    write(p, 100)
    r = RecordingReader.open(p)
    assert r.header["format"] == "mbotd-recording" and r.header["seed"] == 1
    frames = [f for _, f in r.frames()]
    assert frames == [odom(i) for i in range(100)]
    assert r.damage == []
    window = [f.seq for _, f in r.frames(start_ns=odom(10).t, end_ns=odom(19).t)]
    assert window == list(range(10, 20))
    assert list(r.frames(topics=["slam/pose"])) == []


def test_never_overwrites(tmp_path: Path) -> None:
    p = tmp_path / "a.msgpack"
    write(p, 1)
    with pytest.raises(FileExistsError):
        RecordingWriter(p, {})


WRITER = r"""
import sys, time
from mbotd import messages as m
from mbotd.io.recording import RecordingWriter
w = RecordingWriter(sys.argv[1], {"command": "kill-test"})
i = 0
while True:
    f = m.Odometry(i, i, float(i), 0.0, 0.0, 0.0, 0.0)
    w.write(i, "odom", f)
    i += 1
    if i % 50 == 0:
        w.flush()
        print(i, flush=True)
"""


def test_sigkill_mid_recording_keeps_every_flushed_frame(tmp_path: Path) -> None:
    p = tmp_path / "killed.msgpack"
    proc = subprocess.Popen(
        [sys.executable, "-c", WRITER, str(p)], stdout=subprocess.PIPE, text=True
    )
    assert proc.stdout is not None
    flushed = 0
    deadline = time.monotonic() + 30
    while flushed < 5000 and time.monotonic() < deadline:
        flushed = int(proc.stdout.readline())
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    r = RecordingReader.open(p)
    seqs = [f.seq for _, f in r.frames()]
    assert len(seqs) >= flushed >= 5000
    assert seqs == list(range(len(seqs)))
    assert all(d.kind == "truncated" for d in r.damage)


def test_torn_tail_reads_up_to_last_whole_record(tmp_path: Path) -> None:
    p = tmp_path / "a.msgpack"
    write(p, 50)
    data = p.read_bytes()
    p.write_bytes(data[:-7])
    r = RecordingReader.open(p)
    assert [f.seq for _, f in r.frames()] == list(range(49))
    assert len(r.damage) == 1 and r.damage[0].kind == "truncated"


def test_garbage_in_the_middle_is_skipped_and_reported(tmp_path: Path) -> None:
    p = tmp_path / "a.msgpack"
    write(p, 200)
    data = bytearray(p.read_bytes())
    # Find where records 100..102 are and overwrite them with garbage (including fake magic).
    r = RecordingReader.open(p)
    offsets = {rec.frame.seq: rec.offset for rec in r.records()}
    start, end = offsets[100] + 3, offsets[103] - 2
    garbage = (b"\xde\xad" + MAGIC + b"\xff\xff\x00\x00" * 10) * 100
    data[start:end] = garbage[: end - start]
    p.write_bytes(bytes(data))
    r = RecordingReader.open(p)
    seqs = [f.seq for _, f in r.frames()]
    assert seqs == [i for i in range(200) if not 100 <= i <= 102]
    assert len(r.damage) == 1 and r.damage[0].kind == "corrupt"
    assert r.damage[0].offset == offsets[100]
    s = summarize(r)
    assert s["topics"]["odom"]["count"] == 197 and len(s["damage"]) == 1


def test_bad_files_give_specific_errors(tmp_path: Path) -> None:
    with pytest.raises(RecordingError, match="no such file"):
        RecordingReader.open(tmp_path / "missing.msgpack")
    junk = tmp_path / "junk.msgpack"
    junk.write_bytes(b"hello world, not a recording")
    with pytest.raises(RecordingError, match="not an mbotd recording"):
        RecordingReader.open(junk)
    newer = tmp_path / "newer.msgpack"
    head = {"format": "mbotd-recording", "version": FORMAT_VERSION + 1}
    newer.write_bytes(encode_record(msgpack.packb(head)))
    with pytest.raises(RecordingError, match="newer than this mbotd reads"):
        RecordingReader.open(newer)


def test_summary_rates_and_drops(tmp_path: Path) -> None:
    p = tmp_path / "a.msgpack"
    w = RecordingWriter(p, {})
    for i in range(51):
        w.write(odom(i).t, "odom", odom(i))
    st = m.Status(10**9, 0, "bus", "ok", "", {"dropped:odom": 4, "published:odom": 51})
    w.write(st.t, "status/bus", st)
    w.close()
    s = summarize(RecordingReader.open(p))
    assert s["duration_s"] == pytest.approx(1.0)
    assert s["topics"]["odom"] == {"type": "Odometry", "count": 51, "rate_hz": 50.0, "dropped": 4}


def test_quota_removes_oldest_never_current(tmp_path: Path) -> None:
    paths = []
    for i in range(4):
        p = tmp_path / f"20260101-00000{i}-event2.msgpack"
        write(p, 30)
        os.utime(p, (1000 + i, 1000 + i))
        paths.append(p)
    size = paths[0].stat().st_size
    current = tmp_path / "20260101-000009-event2.msgpack"
    write(current, 150)
    os.utime(current, (1, 1))  # oldest by time, but it is the one being written
    total = current.stat().st_size + size
    removed = enforce_quota(tmp_path, total + size // 2, keep=current)
    assert removed == paths[:3]
    assert current.exists() and paths[3].exists()


def test_recording_path_is_dated_and_unique(tmp_path: Path) -> None:
    a = recording_path(tmp_path, "event 2", 0.0)
    assert a.name.endswith("-event-2.msgpack") and len(a.name.split("-")[0]) == 8
    a.write_bytes(b"")
    b = recording_path(tmp_path, "event 2", 0.0)
    assert b != a and b.name.endswith("-event-2-1.msgpack")


@pytest.mark.parametrize("size", [0, 1, 255, 256, 65535, 65536, 300_000])
@pytest.mark.parametrize("t", [0, 127, 128, 1 << 31, (1 << 62) + 5, -1, -(1 << 40)])
def test_frame_records_are_the_bytes_of_the_plain_encoding(size: int, t: int) -> None:
    """The writer's record of a frame (its prefix packed alone, no payload copy) is byte for
    byte ``encode_record(packb([t, topic, encoded]))``, for every msgpack int and bin size."""
    encoded = bytes(range(256)) * (size // 256) + bytes(size % 256)
    for topic in ("odom", "slam/map", "s" * 40, "é/ü"):
        buf = bytearray(b"before")
        append_frame_record(buf, t, topic, encoded)
        plain = encode_record(msgpack.packb([t, topic, encoded], use_bin_type=True))
        assert bytes(buf) == b"before" + plain


def _frames() -> list[tuple[str, m.Frame]]:
    rng = np.random.default_rng(5)
    out: list[tuple[str, m.Frame]] = []
    for i in range(400):
        out.append(("odom", odom(i)))
        if i % 50 == 0:  # maps of 160 KB, as event 2 publishes them
            lo = rng.integers(-100, 100, (400, 400)).astype(np.int8)
            out.append(("slam/map", m.GridMap(odom(i).t, i, lo, -10.0, -10.0, 0.05, i)))
    return out


def test_background_writes_make_the_same_file(tmp_path: Path) -> None:
    """With the writes in the recorder's thread (live runs) the file is byte for byte the
    synchronous writer's, whatever the flush pattern (and the 1 MB auto-flush) did."""
    files = []
    for background in (False, True):
        p = tmp_path / f"{background}.msgpack"
        w = RecordingWriter(p, {"command": "test", "seed": 2}, background=background)
        for k, (topic, f) in enumerate(_frames()):
            w.write(f.t, topic, f)
            if k % 37 == 0:
                w.flush()
        w.close()
        assert w.lost_frames == 0 and w.errors == []
        files.append(p.read_bytes())
    assert files[0] == files[1]
    frames = [f for _, f in RecordingReader.open(tmp_path / "True.msgpack").frames()]
    assert frames == [f for _, f in _frames()]


def test_background_sync_makes_the_flushed_frames_readable(tmp_path: Path) -> None:
    p = tmp_path / "a.msgpack"
    w = RecordingWriter(p, {}, background=True)
    for i in range(10):
        w.write(odom(i).t, "odom", odom(i))
    w.sync()
    assert [f.seq for _, f in RecordingReader.open(p).frames()] == list(range(10))
    w.close()
