"""What the link does on every connection: it asks IDENTIFY, it locks the port, and what other
threads see of its state is a consistent copy."""
import os
import subprocess
import sys
import threading

import pytest

from alfs.link import SensorLink
from alfs.link.ports import PortInUseError
from alfs.protocol import CommandCode, IdentifyFrame, SampleFrame, encode_identify
from alfs.protocol.decoder import Decoder
from alfs_link_testkit import FakeDevice, PtyPort, sample_frames, wait_for


@pytest.fixture
def pty(tmp_path):
    p = PtyPort(tmp_path)
    yield p
    p.close()


ALFS = "import sys; from alfs.cli import main; sys.exit(main())"   # the `alfs` command, in a new process

BOARD_A = IdentifyFrame(1, 2, 3, 0xABCDEF01, 0x00000007, 576)
BOARD_B = IdentifyFrame(1, 4, 0, 0x12345678, 0x00000008, 576)


def test_asks_identify_on_connect_and_after_every_reconnect(pty):
    """The device never sends a boot IDENTIFY here (it booted before anybody listened): the link
    asks, and asks again after the port came back (it may be another board now)."""
    dev = FakeDevice(pty.master, identity=BOARD_A, t0_us=900_000)   # replies just before the samples' times
    dev.start()
    link = SensorLink(pty.path, stale_timeout_s=30, backoff_initial_s=0.02, backoff_max_s=0.1)
    try:
        link.open()
        ident = link.wait_identify(timeout_s=5)
        assert ident == BOARD_A and link.identify == BOARD_A
        assert [c.code for c in dev.commands] == [CommandCode.IDENTIFY]
        snap = link.snapshot()
        assert snap["identify"] == BOARD_A and snap["identified"] and snap["connection"] == 1
        pty.write(b"".join(sample_frames(20)))
        assert wait_for(lambda: link.snapshot()["decoder"]["frames_ok"] >= 22)
        pty.vanish()
        dev.stop()
        assert wait_for(lambda: link.stats.disconnects == 1)
        assert not link.snapshot()["identified"]
        pty.come_back()
        dev2 = FakeDevice(pty.master, identity=BOARD_B, t0_us=1_000_000 + 29 * 6250)
        dev2.start()
        try:
            assert wait_for(lambda: link.stats.reconnects == 1)
            assert link.wait_identify(timeout_s=5) == BOARD_B
            assert [c.code for c in dev2.commands] == [CommandCode.IDENTIFY]
            # frames 20..29 were lost in the outage: the answer to our IDENTIFY is not a reboot, so
            # the seq accounting of the outage still works and the clock map is kept
            pty.write(b"".join(sample_frames(20, start=30)))
            assert wait_for(lambda: link.stats.outages[0].samples_lost == [5, 5])
        finally:
            dev2.stop()
    finally:
        link.close()
    assert link.clock.resets == 0
    assert link.stats.unmatched_replies == 0
    rx = [r for r in _drain(link) if isinstance(r.frame, SampleFrame)]
    assert {r.connection for r in rx[:20]} == {1} and {r.connection for r in rx[20:]} == {2}


def _drain(link):
    out = []
    while True:
        r = link.read(0)
        if r is None:
            return out
        out.append(r)


def test_unasked_identify_is_a_reboot(pty):
    dev = FakeDevice(pty.master, identity=BOARD_A)
    dev.start()
    try:
        with SensorLink(pty.path) as link:
            assert link.wait_identify(5) == BOARD_A
            pty.write(b"".join(sample_frames(10)))
            assert wait_for(lambda: link.snapshot()["decoder"]["frames_ok"] == 12)
            before = link.clock.resets
            pty.write(encode_identify(BOARD_A))          # no REPLY before it: sent at boot
            assert wait_for(lambda: link.clock.resets == before + 1)
    finally:
        dev.stop()


def test_identify_retried_then_given_up_when_nothing_answers(pty):
    dev = FakeDevice(pty.master, mode="silent")
    dev.start()
    try:
        with SensorLink(pty.path, identify_retry_s=0.1, identify_attempts=3) as link:
            assert link.wait_identify(timeout_s=0.6) is None
            assert wait_for(lambda: len(dev.commands) == 3)
            import time
            time.sleep(0.3)
            assert len(dev.commands) == 3                # no more than identify_attempts
            assert link.snapshot()["identify"] is None
    finally:
        dev.stop()
    assert all(c.code == CommandCode.IDENTIFY for c in dev.commands)
    assert len({c.token for c in dev.commands}) == 3


def test_a_second_program_gets_port_in_use(pty):
    with SensorLink(pty.path) as first:
        with pytest.raises(PortInUseError) as exc:
            SensorLink(pty.path).open()
        msg = str(exc.value)
        # the lock is this process's own (/proc/locks): said so, not blamed on the pty's other end
        assert "already open in this program" in msg and pty.path in msg
        # and the owner is not disturbed
        pty.write(b"".join(sample_frames(4)))
        assert wait_for(lambda: first.snapshot()["decoder"]["frames_ok"] == 4)


def test_a_second_alfs_process_is_refused_with_one_line(pty):
    with SensorLink(pty.path, identify_on_connect=False):
        proc = subprocess.run([sys.executable, "-c", ALFS, "stream", "--port", pty.path, "--duration-s", "1"],
                              capture_output=True, text=True, timeout=60)
    err = [l for l in proc.stderr.splitlines() if l.strip()]
    assert proc.returncode == 2, proc.stderr
    assert len(err) == 1 and "in use by another program" in err[0] and pty.path in err[0]
    assert f"pid {os.getpid()}" in err[0]      # the holder is named (Linux /proc)


def test_port_released_is_free_again(pty):
    with SensorLink(pty.path, identify_on_connect=False):
        pass
    with SensorLink(pty.path, identify_on_connect=False) as again:
        assert again.connected


class _HaltingDecoder(Decoder):
    """Stops in the middle of the first feed of at least `min_len` bytes (after counting the bytes,
    before the frames) until released."""

    def __init__(self, min_len):
        super().__init__()
        self.min_len = min_len
        self.inside = threading.Event()
        self.release = threading.Event()

    def feed(self, data):
        if len(data) < self.min_len or self.inside.is_set():
            return super().feed(data)
        self.stats.bytes_in += len(data)
        self.inside.set()
        self.release.wait(10)
        self.stats.bytes_in -= len(data)
        return super().feed(data)


def test_snapshot_never_shows_a_half_processed_chunk(pty):
    """Another thread's snapshot waits for the reader to finish the chunk it is on: the decoder's
    byte accounting (bytes in = accepted + discarded + pending) holds in every snapshot."""
    link = SensorLink(pty.path, identify_on_connect=False)
    frames = sample_frames(6)
    link.decoder = dec = _HaltingDecoder(min_len=2 * len(frames[0]))
    with link:
        pty.write(b"".join(frames))
        assert dec.inside.wait(5)
        got = {}
        t = threading.Thread(target=lambda: got.setdefault("snap", link.snapshot()), daemon=True)
        t.start()
        t.join(0.3)
        assert t.is_alive(), "snapshot() read the state while the reader was changing it"
        dec.release.set()
        t.join(5)
    # bytes counted and frames decoded belong to the same finished chunks: what is not in an
    # accepted frame is at most one partial frame still pending (halted, it was all bytes, no frame)
    d = got["snap"]["decoder"]
    n = len(frames[0])
    assert d["bytes_discarded"] == 0 and d["frames_ok"] >= 1
    assert d["frames_ok"] * n <= d["bytes_in"] < (d["frames_ok"] + 1) * n


def test_a_bug_in_the_reader_ends_the_link_with_an_error_not_a_stall(pty):
    class Broken(Decoder):
        def feed(self, data):
            raise RuntimeError("boom")
    link = SensorLink(pty.path, identify_on_connect=False)
    link.decoder = Broken()
    from alfs.errors import LinkError
    with link:
        pty.write(b"".join(sample_frames(2)))
        with pytest.raises(LinkError, match="internal error while reading .*RuntimeError: boom"):
            for _ in range(100):
                link.read(0.05)
