"""SensorLink on a pty: fault injection with exact counters, vanishing port, commands."""
import numpy as np
import pytest

from alfs.errors import LinkError, ProtocolError, ProtocolVersionError
from alfs.link import SensorLink
from alfs.protocol import CommandCode, SampleFrame, encode_frame, encode_sample
from alfs_link_testkit import (
    PERIOD_US, FakeDevice, PtyPort, SocketPort, inject, sample_frames, wait_for, write_in_chunks,
)


@pytest.fixture
def pty(tmp_path):
    p = PtyPort(tmp_path)
    yield p
    p.close()


def received_samples(link, n_expected, timeout_s=10.0):
    got = []
    import time
    deadline = time.monotonic() + timeout_s
    while len(got) < n_expected and time.monotonic() < deadline:
        r = link.read(0.1)
        if r is not None and isinstance(r.frame, SampleFrame):
            got.append(r)
    return got


@pytest.fixture(params=["pty", "socket"])
def transport(request, tmp_path):
    """The same byte stream through each backend (contract test)."""
    p = PtyPort(tmp_path) if request.param == "pty" else SocketPort()
    yield p
    p.close()


@pytest.mark.parametrize("seed", [1, 2, 5])   # seed 5 also hits a frame with an empty last COBS block
def test_injected_faults_counted_exactly(transport, seed):
    pty = transport
    rng = np.random.default_rng(seed)
    n = 600
    frames = sample_frames(n)
    # one fault per chosen frame, never in the first or last 4 frames, at least 3 good
    # frames between faults (so every fault is its own resync)
    kinds = ["corrupt", "drop_tail", "bad_code", "drop_delim", "insert"]
    plan = {}
    i = 6
    while i < n - 6:
        plan[i] = kinds[int(rng.integers(len(kinds)))]
        i += int(rng.integers(4, 12))
    wire, expect, lost = inject(frames, plan, rng)
    kept = [k for k in range(n) if k not in lost]
    with SensorLink(pty.path, stale_timeout_s=30) as link:
        write_in_chunks(pty, wire, rng)
        got = received_samples(link, len(kept))
        assert wait_for(lambda: link.decoder.stats.bytes_in == len(wire))
    # every frame not hit by a fault arrives: recovery within the faulty frame
    assert [(r.frame.chip, r.frame.seq) for r in got] == [(k % 2, k // 2) for k in kept]
    st = link.decoder.stats
    for name, value in expect.items():
        assert getattr(st, name) == value, (name, getattr(st, name), value)
    assert st.frames_ok == len(kept)
    assert st.unknown_type == st.version_mismatch == st.field_errors == 0
    assert st.seq_gaps == [sum(1 for k in lost if k % 2 == c) for c in (0, 1)]
    assert link.stats.bytes_read == len(wire)
    assert link.stats.disconnects == 0


def test_port_vanishes_and_comes_back(pty):
    frames = sample_frames(140)
    link = SensorLink(pty.path, stale_timeout_s=30, backoff_initial_s=0.02, backoff_max_s=0.1)
    with link:
        pty.write(b"".join(frames[:50]) + frames[50][:7])   # ends in half a frame
        assert len(received_samples(link, 50)) == 50
        assert wait_for(lambda: link.decoder.pending_bytes == 7)
        pty.vanish()
        assert wait_for(lambda: link.stats.disconnects == 1)
        assert not link.connected
        import time
        time.sleep(0.5)                    # frames 50..89 are sent while nobody listens
        pty.come_back()
        assert wait_for(lambda: link.stats.reconnects == 1)
        pty.write(b"".join(frames[90:]))
        after = received_samples(link, 50)
    assert [(r.frame.chip, r.frame.seq) for r in after] == [(k % 2, k // 2) for k in range(90, 140)]
    (outage,) = link.stats.outages
    assert outage.reopen_attempts >= 1
    assert outage.end_host_s - outage.start_host_s >= 0.5
    assert outage.samples_lost == [20, 20]
    assert outage.device_gap_s == [pytest.approx(21 * PERIOD_US * 1e-6)] * 2
    st = link.decoder.stats
    assert st.seq_gaps == [20, 20]
    assert st.bytes_discarded == 7 and st.resyncs == 1   # the half frame, once
    assert st.frames_rejected == 0
    assert link.stats.samples_lost_in_outages() == [20, 20]


def test_gives_up_after_limit(pty):
    link = SensorLink(pty.path, backoff_initial_s=0.02, backoff_max_s=0.05, give_up_after_s=0.3)
    with link:
        pty.write(sample_frames(1)[0])
        assert received_samples(link, 1)
        pty.vanish()
        with pytest.raises(LinkError, match="did not come back within 0.3 s"):
            for _ in range(100):
                link.read(0.1)


def test_silent_port_counts_as_outage(pty):
    with SensorLink(pty.path, stale_timeout_s=0.2, backoff_initial_s=0.02) as link:
        assert wait_for(lambda: link.stats.disconnects >= 1, timeout_s=3)
        assert "no data" in link.stats.outages[0].reason
        assert wait_for(lambda: link.stats.reconnects >= 1, timeout_s=3)


def test_send_command_matches_token(pty):
    dev = FakeDevice(pty.master, mode="stale_first")
    dev.start()
    try:
        with SensorLink(pty.path, identify_on_connect=False) as link:   # only our commands
            r1 = link.send_command(CommandCode.PING, timeout_s=2)
            r2 = link.send_command(CommandCode.STOP, timeout_s=2)
    finally:
        dev.stop()
    assert (r1.code, r1.token, r1.ok) == (4, 0, True)
    assert (r2.code, r2.token) == (2, 1)
    assert [(c.code, c.token) for c in dev.commands] == [(4, 0), (2, 1)]
    assert link.stats.unmatched_replies == 2     # the stale ones
    # replies carry device time: the clock has an observation
    assert link.clock.synced


def test_send_command_timeout_names_command_and_port(pty):
    dev = FakeDevice(pty.master, mode="silent")
    dev.start()
    try:
        with SensorLink(pty.path, identify_on_connect=False) as link:
            with pytest.raises(LinkError, match=r"no REPLY to PING \(token 0\) from .*alfs-port within 0.2 s"):
                link.send_command(CommandCode.PING, timeout_s=0.2)
    finally:
        dev.stop()
    assert len(dev.commands) == 1


def test_unknown_command_code_refused(pty):
    with SensorLink(pty.path) as link:
        with pytest.raises(ProtocolError, match="unknown command code 9"):
            link.send_command(9)


def test_version_mismatch_names_both_versions(pty):
    body_v3 = bytes([0x31]) + bytes(11)   # a sustained run of well-formed v3 frames (docs/protocol.md)
    with SensorLink(pty.path) as link:
        pty.write(sample_frames(1)[0] + encode_frame(body_v3) * 8 + sample_frames(1, start=1)[0])
        first = link.read(2.0)
        assert isinstance(first.frame, SampleFrame)
        with pytest.raises(ProtocolVersionError) as info:
            for _ in range(50):
                link.read(0.1)
    msg = str(info.value)
    assert "speaks protocol v3" in msg and "this host speaks v2" in msg and "alfs-port" in msg
    assert "update the host software" in msg


def test_received_times_follow_device_clock(pty):
    with SensorLink(pty.path) as link:
        pty.write(b"".join(sample_frames(40)))
        got = received_samples(link, 40)
    t_dev = np.array([r.t_device_us for r in got])
    assert np.all(np.diff(t_dev) == PERIOD_US // 2)
    t_host = np.array([r.t_host_s for r in got])
    # mapped at arrival: never after the receive time (transport only adds delay)
    assert np.all(t_host <= np.array([r.rx_host_s for r in got]) + 1e-9)
    # mapped afterwards with the settled clock (one bin: unit slope): device spacing kept
    later = np.array([link.clock.to_host_s(r.frame.t_us, r.rx_host_s) for r in got])
    assert np.allclose(np.diff(later), PERIOD_US / 2 * 1e-6, rtol=0, atol=1e-9)


def test_a_trickled_frame_wakes_the_reader_once_and_a_trailing_short_frame_still_arrives(pty):
    """Bytes written one at a time (as a 57600-baud UART delivers them): the reader sleeps in the kernel until
    the frame in progress can be complete (tty VMIN from the decoder), so about one read per frame instead of
    one per byte or two; every frame arrives, and a 12-byte REPLY after the last sample, with nothing after
    it (VMIN at a SAMPLE's 16 bytes while samples flow), is still read (at the read timeout)."""
    import time
    from alfs.protocol.encode import encode_reply
    from alfs.protocol.frames import ReplyFrame
    n = 60
    frames = sample_frames(n)
    with SensorLink(pty.path, stale_timeout_s=30, identify_on_connect=False) as link:
        reads0 = link.stats.reads
        for f in frames:
            for b in f:
                pty.write(bytes([b]))
                time.sleep(0.0002)
            time.sleep(0.002)
        pty.write(encode_reply(ReplyFrame(int(CommandCode.PING), 9, 0, 123)))
        got = []
        deadline = time.monotonic() + 5.0
        while len(got) < n + 1 and time.monotonic() < deadline:
            r = link.read(0.1)
            if r is not None:
                got.append(r.frame)
        reads = link.stats.reads - reads0
    assert [(f.chip, f.seq) for f in got[:n]] == [(k % 2, k // 2) for k in range(n)]
    assert got[n].token == 9
    # one read per frame, a few more for the frames the writer's sleeps split unevenly and the trailing reply
    assert reads <= 1.3 * n + 4, f"{reads} reads for {n + 1} frames"
