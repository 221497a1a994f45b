"""The live view's model (review 35525ed finding 23): after the session is CLOSED no intensity of the last
command is shown (the stop sent zero); the decoder's rejected chunks are counted from the session's start,
not the resync of the first bytes read at connect."""
import os
from types import SimpleNamespace

from alfs.protocol.decoder import DecoderStats
from alfs.session.loop import LoopStats
from alfs.session.view import plain_line, view_model
from alfs.stim.profile import load_profile
from alfs.stim.stimulator import Setpoint
from alfs.sim.sensor import REPO_ROOT

PROFILE = load_profile(REPO_ROOT / "profiles" / "sim_participant.toml")


def fake_session(state, errors_now, errors_at_start):
    n = len(PROFILE.channels)
    cmd = SimpleNamespace(governed=tuple(Setpoint(c.channel, 21.0, 300.0) for c in PROFILE.channels),
                          governed_values=(21.0,) * n, requested=(21.0,) * n)
    loop = SimpleNamespace(stats=LoopStats(frames=10), snapshot={}, trace=[], last_fault="", last_command=cmd)
    link = SimpleNamespace(port="/dev/x", decoder=SimpleNamespace(stats=DecoderStats(crc_errors=errors_now)))
    gov = SimpleNamespace(caps={c.channel: (45.0, "charge") for c in PROFILE.channels}, faults=())
    return SimpleNamespace(loop=loop, state=state, t_start_s=1.0, record_path="r.h5", link=link,
                           rates_hz=lambda: (80.0, 93.4, float("nan")), governor=gov, pipeline=None,
                           profile=PROFILE, countdown_text="", supply=None, decoder_errors_at_start=errors_at_start,
                           arm_refusals=lambda: [])


def test_closed_session_shows_no_intensity():
    armed = view_model(fake_session("armed", 1, 1), 5.0)
    assert [c["governed"] for c in armed["channels"]] == [21.0] * len(PROFILE.channels)
    closed = view_model(fake_session("closed", 1, 1), 5.0)
    assert [c["governed"] for c in closed["channels"]] == [0.0] * len(PROFILE.channels)
    assert "=21" not in plain_line(closed) and "AD=0" in plain_line(closed)


def test_decoder_errors_counted_from_the_session_start():
    assert view_model(fake_session("armed", 1, 1), 5.0)["decoder_errors"] == 0      # the resync at connect
    assert view_model(fake_session("armed", 4, 1), 5.0)["decoder_errors"] == 3


def _drain(fd):
    import select
    out = b""
    while select.select([fd], [], [], 0.2)[0]:
        chunk = os.read(fd, 65536)
        if not chunk:
            break
        out += chunk
    return out


def test_log_lines_go_through_the_live_screen_and_fg_redraws_it():
    """Review 35525ed finding 23: log lines written straight to the terminal under the rich screen (the
    governor's warnings at Ctrl-C) and the shell's output while stopped by Ctrl-Z left stacked header lines.
    On a pseudo-terminal: while live, the root logger's terminal handler writes through rich's stderr proxy
    (the line appears once, above the screen); after `resumed` (SIGCONT) the next update clears the screen."""
    import logging
    import sys
    from alfs.session.view import Screen
    master, slave = os.openpty()
    out = os.fdopen(slave, "w")
    before = sys.stderr
    h = logging.StreamHandler(before)
    root = logging.getLogger()
    root.addHandler(h)
    try:
        with Screen(out, live=True) as scr:
            assert h.stream is sys.stderr and sys.stderr is not before      # rich's proxy while live
            logging.getLogger("alfs.test").warning("stimulation disarmed: test")
            scr.update(view_model(fake_session("armed", 1, 1), 5.0))
            first = _drain(master)
            scr.resumed()
            scr.update(view_model(fake_session("armed", 1, 1), 6.0))
            second = _drain(master)
        assert h.stream is before                                          # restored after the screen
    finally:
        root.removeHandler(h)
        out.close()
        os.close(master)
    assert first.count(b"stimulation disarmed: test") == 1
    assert b"\x1b[2J" not in first and b"\x1b[2J" in second               # cleared once, after fg


def test_plain_view_shows_the_whole_fault_with_what_to_do():
    """Before the fix the plain line cut the fault at 120 characters: "What to do:" of a real message (the
    governor's text for controller_error, 250 characters) never reached an operator reading a pipe or a log."""
    from alfs.stim.faults import FaultKind
    s = fake_session("fault", 1, 1)
    msg = FaultKind.controller_error.message("controller error at phase 88.4 %: InjectedFault: injected exception")
    s.loop.last_fault = f"[controller_error] {msg}"
    assert len(s.loop.last_fault) > 120 and "What to do:" in msg
    text = plain_line(view_model(s, 5.0))
    status, fault = text.split("\n")
    assert "| FAULT |" in status and "fault: next line" in status
    assert fault == "FAULT " + s.loop.last_fault and fault.endswith(FaultKind.controller_error.action)
    assert "\n" not in plain_line(view_model(fake_session("armed", 1, 1), 5.0))
