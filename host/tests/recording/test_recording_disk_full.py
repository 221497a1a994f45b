"""A full disk: the recorder says so before anything is lost (fault ``disk_full``), refuses to start without
room, keeps a closing reserve, and a recording closed on a full disk still opens.

The last test fills a real file system (a small tmpfs, so it needs root, as CI runs): before the closing
reserve, closing on a full disk left a file that HDF5 refused to open ("already open for write"), which the
fault campaign's disk-full scenario caught (hil_tests/fault_campaign). The reference for the content is what
the test gave the recorder and the rows the recorder reported flushed."""
import os
import subprocess

import numpy as np
import pytest

from alfs.errors import RecorderError
from alfs.link.sensor_link import Received
from alfs.protocol.frames import SampleFrame
from alfs.recording.reader import open_recording
from alfs.recording.writer import SessionRecorder


def _frames(rec, start, n):
    for k in range(start, start + n):
        rec.sensor_frame(Received(SampleFrame(k % 2, k, 1000 * k, k, 0), float(k)))


def test_less_free_space_than_the_next_blocks_need_is_a_fault_before_anything_is_lost(tmp_path):
    path = tmp_path / "s.h5"
    faults = []
    rec = SessionRecorder(path, threaded=False, on_fault=faults.append).open()
    _frames(rec, 0, 50)
    rec.service()
    assert faults == []                                 # the real disk has room
    rec.free_bytes = lambda: 100_000                    # now it has not: less than the next chunks need
    _frames(rec, 50, 50)
    rec.service()
    assert [f.kind for f in faults] == ["disk_full"]
    msg = faults[0].message
    assert str(path) in msg and "disk is full" in msg and "free disk space" in msg.lower() and "(q)" in msg
    _frames(rec, 100, 50)                               # the writer keeps writing what fits
    rec.service()
    assert len(faults) == 1                             # reported once
    summary = rec.close()
    assert summary.closed_cleanly and summary.rows_dropped == 0
    with open_recording(path) as r:
        np.testing.assert_array_equal(r.sensor.samples.seq, np.arange(150))
        codes = [(e.kind, e.code) for e in r.log_events()]
        assert ("recorder", "disk_full") in codes


def test_a_disk_without_room_for_the_first_blocks_is_refused_at_the_start(tmp_path, monkeypatch):
    path = tmp_path / "s.h5"
    monkeypatch.setattr(SessionRecorder, "free_bytes", lambda self: 200_000)
    with pytest.raises(RecorderError) as e:
        SessionRecorder(path, threaded=False).open()
    assert str(path) in str(e.value) and "MiB free" in str(e.value) and "another disk" in str(e.value)
    assert not path.exists()
    assert not (tmp_path / ".s.h5.closing-reserve").exists()


def test_the_closing_reserve_is_held_while_recording_and_given_back_at_the_close(tmp_path):
    path = tmp_path / "s.h5"
    rec = SessionRecorder(path, threaded=False, closing_reserve_bytes=300_000).open()
    reserve = tmp_path / ".s.h5.closing-reserve"
    assert reserve.exists() and reserve.stat().st_size == 300_000
    assert reserve.stat().st_blocks * 512 >= 300_000    # allocated, not a sparse promise
    _frames(rec, 0, 10)
    rec.close()
    assert not reserve.exists()


def test_the_closing_reserve_is_given_back_when_the_writer_fails(tmp_path):
    path = tmp_path / "s.h5"
    rec = SessionRecorder(path, threaded=False, inject_write_error=("sensor/samples", 5)).open()
    _frames(rec, 0, 10)
    rec.service()
    assert [f.kind for f in rec.faults] == ["write_error"]
    assert not (tmp_path / ".s.h5.closing-reserve").exists()
    rec.close()


def _root_tmpfs(path, size_kib):
    if os.geteuid() != 0:
        pytest.skip("mounting a small tmpfs needs root (CI runs as root)")
    path.mkdir()
    p = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size_kib}k,mode=0700", "tmpfs", str(path)],
                       capture_output=True, text=True)
    if p.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {p.stderr.strip()}")


def _fill(folder):
    fd = os.open(folder / "filler.bin", os.O_WRONLY | os.O_CREAT, 0o600)
    try:
        while True:
            try:
                if os.write(fd, b"\0" * 65536) < 65536:
                    break
            except OSError:
                break
    finally:
        os.close(fd)
    st = os.statvfs(folder)
    return st.f_bavail * st.f_frsize


def test_a_recording_closed_on_a_full_disk_opens_with_everything_flushed(tmp_path):
    disk = tmp_path / "disk"
    _root_tmpfs(disk, 6 * 1024)
    try:
        path = disk / "s.h5"
        faults = []
        rec = SessionRecorder(path, threaded=False, on_fault=faults.append).open()
        _frames(rec, 0, 300)
        rec.service()
        assert _fill(disk) < 4096                       # the disk is full now
        _frames(rec, 300, 100)                          # into the current chunk: these still fit
        rec.service()
        flushed = rec.stats().rows_written.get("sensor/samples", 0)
        summary = rec.close()
        with open_recording(path) as r:                 # before the reserve: "already open for write"
            seq = np.asarray(r.sensor.samples.seq)
            assert len(seq) >= min(flushed, 300)
            np.testing.assert_array_equal(seq, np.arange(len(seq)))
            if summary.closed_cleanly:                  # the close had room: every row given is in the file
                assert len(seq) == 400 and r.attrs.get("closed_cleanly")
        assert "disk_full" in [f.kind for f in faults]
        assert not (disk / ".s.h5.closing-reserve").exists()
    finally:
        subprocess.run(["umount", "-l", str(disk)], capture_output=True)
