"""The operator's side of `alfs session`, run as a person runs it (the command in its own process) on the
simulated devices: losing the key input, the signals a terminal sends (hang-up, Ctrl-Z, Ctrl-\\, SIGTERM,
Ctrl-C). The reference is the simulated RehaStim2's own log: when it was told to stop, and by whom (the
host's zero update or stop command, not its own 1.2 s watchdog).

Limits (docs/safety.md L7, L13-L15): the zero reaches the device within 50 ms of the event; a loaded shared
machine adds `SLACK_S` (the device is another process that must be scheduled to log it). Without the
controls the zero came from the device's watchdog 1.2 s later (review 35525ed, findings 1 and 2).
"""
import os
import signal
import termios
import time

import pytest

from alfs.recording.reader import open_recording
from session_cli import SLACK_S, Rig, write_pushes

ZERO_S = 0.05


@pytest.fixture(scope="module")
def tables(tmp_path_factory):
    from alfs.session.control import load_control
    from alfs.session.settings import SessionSettings
    d = tmp_path_factory.mktemp("tables")
    control = load_control(SessionSettings().changed({("emg", "enabled"): False, ("control", "fusion"): "full",
                                                       ("tables", "cache_dir"): str(d)}))
    return d, control


def armed_rig(tmp_path, tables, **kw):
    d, control = tables
    csv = write_pushes(tmp_path / "pushes.csv", control, [("rest", 6.0), ("pushes", 80)])
    return Rig(tmp_path, d, pushes_csv=csv, **kw)


def arm_and_wait_for_stimulation(rig, child, timeout_s=45.0):
    """Arm, and wait until the device stimulates. A timing fault of a loaded machine (watchdog, stale force:
    the 100 ms limits are the product's) latches the governor before the pushes stimulate: the operator
    re-arms then, as a person would after reading it; the tests' assertions concern what follows."""
    child.wait_line("session started DISARMED", 40)
    child.key("a")
    child.wait_line("armed by the operator", 10)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            return rig.wait_stimulating(3.0)
        except TimeoutError:
            if any("| FAULT |" in x for x in child.lines[-2:]):      # the status line, then the fault's
                child.key("a")
    raise AssertionError(f"the device never stimulated; output:\n{child.text[-3000:]}\n{child.err[-2000:]}")


def events(path):
    with open_recording(path) as r:
        return r.table("events/log").rows(), r.closed_cleanly


def assert_zeroed_by_the_host(rig, t_event):
    z = rig.stopped_after(t_event)
    assert z is not None, "the device never stopped after the event"
    assert z["t_s"] - t_event <= ZERO_S + SLACK_S, f"zero {1e3 * (z['t_s'] - t_event):.0f} ms after the event"
    assert z["why"] != "watchdog", z
    lapses = [e for e in rig.device.events("watchdog_lapse") if e["t_s"] >= t_event]
    assert not lapses or lapses[0]["t_s"] > z["t_s"], "stopped by the device's own watchdog, not by the host"
    return z


def test_end_of_the_key_input_while_armed_zeroes_and_ends_the_session(tmp_path, tables, product_elf):
    with armed_rig(tmp_path, tables) as rig:
        child = rig.run()
        arm_and_wait_for_stimulation(rig, child)
        t_eof = time.monotonic()
        child.close_keys()                                 # the program sending the keys died
        z = assert_zeroed_by_the_host(rig, t_eof)
        rc = child.wait(30)
        assert rc == 3, (rc, child.err[-2000:])
        assert not rig.stimulating_between(z["t_s"], time.monotonic()), "stimulation after the key input ended"
        assert "the operator's key input ended" in child.text and "session ended" in child.text
        ev, clean = events(tmp_path / "r.h5")
        assert clean
        f = [e for e in ev if e["kind"] == "fault" and e["code"] == "operator_stop"]
        assert f and "key input ended" in f[0]["message"] and "What to do" in f[0]["message"]


@pytest.mark.parametrize("sig, code", [(signal.SIGHUP, 129), (signal.SIGQUIT, 131), (signal.SIGTERM, 143),
                                       (signal.SIGINT, 130)], ids=["SIGHUP", "SIGQUIT", "SIGTERM", "SIGINT"])
def test_a_signal_while_armed_zeroes_first_then_closes_and_summarises(tmp_path, tables, product_elf, sig, code):
    with armed_rig(tmp_path, tables) as rig:
        child = rig.run()
        arm_and_wait_for_stimulation(rig, child)
        t_sig = time.monotonic()
        child.proc.send_signal(sig)
        assert_zeroed_by_the_host(rig, t_sig)
        rc = child.wait(30)
        assert rc == code, (rc, child.err[-2000:])
        name = signal.Signals(sig).name
        reason = "Ctrl-C" if sig == signal.SIGINT else f"signal {name}"
        assert f"session ended ({reason})" in child.text, child.text[-2000:]
        assert "stimulated:" in child.text                 # the summary is printed
        assert "Traceback" not in child.err
        ev, clean = events(tmp_path / "r.h5")
        assert clean
        f = [e for e in ev if e["kind"] == "fault" and e["code"] == "signal"]
        assert f and name in f[0]["message"]


def test_ctrl_z_zeroes_before_the_process_stops_and_fg_brings_single_keys_back(tmp_path, tables, product_elf):
    """Keys on a terminal (a pty in cbreak mode). SIGTSTP: the device is zeroed (a latched `signal` fault),
    the terminal gets its own mode back, then the process stops; SIGCONT (`fg`): cbreak again, so that one
    `q` byte, without Enter, ends the session."""
    with armed_rig(tmp_path, tables) as rig:
        child = rig.run(tty=True, own_group=True)        # its own process group of this session: not orphaned
        arm_and_wait_for_stimulation(rig, child)
        master = child.keys_fd
        assert not termios.tcgetattr(master)[3] & termios.ICANON       # cbreak while it runs
        t_sig = time.monotonic()
        child.proc.send_signal(signal.SIGTSTP)
        assert_zeroed_by_the_host(rig, t_sig)
        deadline = time.monotonic() + 10
        state = "?"
        while time.monotonic() < deadline:
            with open(f"/proc/{child.proc.pid}/stat") as fh:
                state = fh.read().rsplit(")", 1)[1].split()[0]
            if state == "T":
                break
            time.sleep(0.02)
        assert state == "T", "the process did not stop after SIGTSTP"
        assert termios.tcgetattr(master)[3] & termios.ICANON        # the terminal's own mode while stopped
        time.sleep(1.0)
        assert not rig.stimulating_between(t_sig + ZERO_S + SLACK_S, time.monotonic())
        child.proc.send_signal(signal.SIGCONT)
        deadline = time.monotonic() + 10
        while termios.tcgetattr(master)[3] & termios.ICANON and time.monotonic() < deadline:
            time.sleep(0.02)
        assert not termios.tcgetattr(master)[3] & termios.ICANON, "cbreak not set again after fg"
        time.sleep(0.5)
        assert not rig.stimulating_between(t_sig + ZERO_S + SLACK_S, time.monotonic()), "latched until re-armed"
        child.key("q")                                       # one byte, no Enter
        rc = child.wait(30)
        assert rc == 0, (rc, child.err[-2000:])
        assert "session ended (operator pressed q)" in child.text
        ev, clean = events(tmp_path / "r.h5")
        assert clean
        f = [e for e in ev if e["kind"] == "fault" and e["code"] == "signal"]
        assert f and "SIGTSTP" in f[0]["message"]
