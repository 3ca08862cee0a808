"""The recorder keeps others' data, reads past a damaged header, and survives a full disk."""

from __future__ import annotations

import errno
import os
from pathlib import Path

import pytest

from mbotd import messages as m
from mbotd.io.recording import (
    MAGIC,
    RecordingError,
    RecordingReader,
    RecordingWriter,
    enforce_quota,
    is_own_recording,
)


def odom(i: int) -> m.Odometry:
    return m.Odometry(i * 20_000_000, i, i * 0.01, 0.0, 0.0, 0.0, 0.0)


def write(path: Path, n: int) -> Path:
    w = RecordingWriter(path, {"command": "test", "seed": 1})
    for i in range(n):
        w.write(odom(i).t, "odom", odom(i))
    w.close()
    return path


def test_quota_touches_only_its_own_recordings_oldest_first(tmp_path: Path) -> None:
    own = [write(tmp_path / f"20260101-00000{i}-event2.msgpack", 200) for i in range(3)]
    for i, p in enumerate(own):
        os.utime(p, (1000 + i, 1000 + i))
    size = own[0].stat().st_size
    # Somebody else's files, all older than ours, all big:
    foreign_named_like_ours = tmp_path / "20200101-000000-notes.msgpack"
    foreign_named_like_ours.write_bytes(b"\x00" * 10 * size)  # right name, not a recording
    user_output = write(tmp_path / "new.msgpack", 2000)  # a recording, but named by a user
    damaged = write(tmp_path / "20200101-000001-run.msgpack", 200)
    data = bytearray(damaged.read_bytes())
    data[20] ^= 0xFF  # its header no longer checks
    damaged.write_bytes(bytes(data))
    target = tmp_path / "elsewhere.msgpack"
    write(target, 10)
    link = tmp_path / "20200101-000002-event1.msgpack"
    link.symlink_to(target)
    for p in (foreign_named_like_ours, user_output, damaged):
        os.utime(p, (1, 1), follow_symlinks=False)
    current = tmp_path / "20260101-000009-event2.msgpack"
    write(current, 10)
    assert [is_own_recording(p) for p in (own[0], foreign_named_like_ours, user_output,
                                          damaged, link)] == [True, False, False, False, False]
    told: list[tuple[Path, int]] = []
    removed = enforce_quota(tmp_path, 2 * size, keep=current, on_remove=lambda p, n: told.append(
        (p, n)))
    assert removed == own[:2]  # oldest of its own first, until its own fit the quota
    assert told == [(own[0], size), (own[1], size)]
    for p in (foreign_named_like_ours, user_output, damaged, link, target, current, own[2]):
        assert os.path.lexists(p), p


def test_quota_survives_a_recording_removed_by_another_process_meanwhile(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Two runs share a recording directory: one removes a file while the other lists it."""
    import mbotd.io.recording as rec

    own = [write(tmp_path / f"20260101-00000{i}-event2.msgpack", 200) for i in range(3)]
    for i, p in enumerate(own):
        os.utime(p, (1000 + i, 1000 + i))
    size = own[0].stat().st_size
    current = tmp_path / "20260101-000009-event2.msgpack"
    write(current, 10)
    real = rec.is_own_recording

    def racing(p: Path) -> bool:
        ok = real(p)
        if p == own[1]:
            p.unlink()  # the other run's sweep, between our check and our stat
        return ok

    monkeypatch.setattr(rec, "is_own_recording", racing)
    removed = enforce_quota(tmp_path, 2 * size, keep=current)
    assert removed == [own[0]]  # own[1] was already gone and not counted
    assert own[2].exists() and current.exists()


def test_quota_is_logged_at_warning_and_spares_an_explicit_output_dir(tmp_path: Path) -> None:
    from mbotd.clock import run_virtual
    from mbotd.config import load_config
    from mbotd.runtime import Runtime, TaskContext, TaskPolicy, TaskSpec

    rec_dir = tmp_path / "rec"
    rec_dir.mkdir()
    old = write(rec_dir / "20200101-000000-event2.msgpack", 20000)
    os.utime(old, (1, 1))
    mine = tmp_path / "mine"
    mine.mkdir()
    other = write(mine / "20200101-000000-event2.msgpack", 20000)

    async def idle(ctx: TaskContext) -> None:
        await ctx.clock.sleep(0.1)

    logs: list[m.LogEvent] = []

    def run(recording_file: Path | None) -> None:
        cfg = load_config(None, [f"recording.directory='{rec_dir}'", "recording.quota_mb=1"],
                          env={})
        rt = Runtime(cfg, [TaskSpec("idle", idle, TaskPolicy.MAIN)], record=True,
                     recording_file=recording_file)
        rt.bus.tap(lambda topic, f: logs.append(f) if isinstance(f, m.LogEvent) else None)
        assert run_virtual(rt.run()).status == 0

    run(mine / "new.msgpack")  # an explicit output elsewhere: no quota there, nor here
    assert other.exists() and old.exists()
    big = write(rec_dir / "20200101-000001-event2.msgpack", 60000)
    os.utime(big, (2, 2))
    run(None)  # a run recording into the directory: the oldest own recordings go
    assert not old.exists()
    removals = [e for e in logs if e.event == "recording removed by quota"]
    assert removals and all(e.level == "warning" for e in removals)
    assert removals[0].fields["path"] == str(old)


def test_damaged_header_still_yields_every_valid_record(tmp_path: Path) -> None:
    p = write(tmp_path / "a.msgpack", 100)
    data = bytearray(p.read_bytes())
    data[30] ^= 0x5A  # inside the header's payload: its checksum fails
    p.write_bytes(bytes(data))
    r = RecordingReader.open(p)
    assert r.header["damaged_header"] is True
    frames = list(r.frames())
    assert len(frames) == 100 and frames[-1][1] == odom(99)
    assert r.damage[0].offset == 0 and r.damage[0].kind == "corrupt"
    data[:4] = b"XXXX"  # the magic too
    p.write_bytes(bytes(data))
    assert len(list(RecordingReader.open(p).frames())) == 100
    junk = tmp_path / "junk.msgpack"
    junk.write_bytes(MAGIC + b"\x00" * 200)
    with pytest.raises(RecordingError, match="header is damaged"):
        RecordingReader.open(junk)


@pytest.mark.parametrize("background", [False, True])
def test_full_disk_keeps_everything_flushed_before_and_resumes(tmp_path: Path,
                                                               background: bool) -> None:
    """The same with the writes in the recorder's thread (live runs): a fault applies to the
    flushes after it, its losses are counted by the next flush and the close."""
    errors: list[str] = []
    p = tmp_path / "r.msgpack"
    w = RecordingWriter(p, {}, on_error=errors.append, background=background)
    for i in range(100):
        w.write(odom(i).t, "odom", odom(i))
    w.flush()
    w.inject_error(OSError(errno.ENOSPC, os.strerror(errno.ENOSPC)))
    for i in range(100, 150):
        w.write(odom(i).t, "odom", odom(i))
    w.flush()  # fails: half the buffer reaches the disk, torn (in the thread: meanwhile)
    for i in range(150, 160):
        w.write(odom(i).t, "odom", odom(i))
    w.sync()  # still failing
    assert w.lost_frames == 60 and len(errors) == 1
    assert "No space left on device" in errors[0] and "flushed before is kept" in errors[0]
    w.inject_error(None)
    for i in range(160, 170):
        w.write(odom(i).t, "odom", odom(i))
    w.close()
    assert len(errors) == 2 and "60 frames lost" in errors[1]
    r = RecordingReader.open(p)
    seqs = [f.seq for _, f in r.frames()]
    assert seqs[:100] == list(range(100))  # everything flushed before the disk filled
    assert seqs[-10:] == list(range(160, 170))  # and what came after it had room again
    assert set(seqs) <= set(range(100)) | set(range(100, 125)) | set(range(160, 170))
