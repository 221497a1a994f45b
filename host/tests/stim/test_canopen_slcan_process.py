"""The host on python-can's slcan interface against the simulated node in another process.

The node process runs the simulated adapter on a pty, exactly what a CANable is to the host, and
writes its log (node monotonic time; CLOCK_MONOTONIC is shared by the processes of one machine).
Timing assertions are on the node's own clock and bounded by one period of the mechanism they test
(the host heartbeat, 25 ms); nothing waits on a tight wall-clock sleep.
"""
import os
import stat
from pathlib import Path
import threading
import time

import pytest

from alfs.errors import StimulatorError, StimulatorNackError, StimulatorPortError, StimulatorStoppedError
from alfs.sim.canopen_node import NodeProcess
from alfs.stim import canopen_profile as P
from alfs.stim.canopen_driver import CanopenStimulator, parse_spec
from alfs.stim.stimulator import Setpoint
from stim_testkit import wait_for

NODE = 5
HB_PERIOD_S = P.HOST_HEARTBEAT_PERIOD_S
CONSUMER_S = P.HEARTBEAT_CONSUMER_MS / 1000


@pytest.fixture
def proc(tmp_path):
    with NodeProcess(NODE, tmp_path) as p:
        yield p


@pytest.fixture
def faults():
    return []


@pytest.fixture
def driver(proc, faults):
    drv = CanopenStimulator(parse_spec(f"slcan:{proc.port}:node={NODE}:settle_s=0"))
    drv.set_fault_callback(lambda m, kind=None: faults.append((time.monotonic(), m, kind)))
    yield drv
    drv.close()


def until_stimulating(driver, faults, channels, writer=None):
    """Wait until the node pulses with no fault so far. A run cut before the injection by an overloaded
    machine (host heartbeat or SYNC starved: the node rightly stops) is re-armed as the governor would
    (stop, `_reenable`), at most 3 times, so that what follows tests the injected fault only."""
    for _ in range(3):
        try:
            wait_for(lambda: driver.status().stimulating and not driver._stopped, timeout_s=2.0, what="pulses")
            faults.clear()
            if writer is not None:
                writer.errors.clear()
            return
        except AssertionError:
            driver.stop()
            driver._reenable(40.0, channels)
    pytest.fail("the machine is too loaded: no clean stimulation in 3 tries", pytrace=False)


class Writer:
    """The governor's tick: one `_write` every 10 ms from a thread, recording what was sent."""

    def __init__(self, drv, channels, current_of_tick):
        self.drv, self.channels, self.current_of_tick = drv, channels, current_of_tick
        self.sent, self.errors = [], []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self):
        n = 0
        while not self._stop.is_set():
            sps = [Setpoint(c, self.current_of_tick(n, c), 300) for c in self.channels]
            try:
                self.sent.append(self.drv._write(sps))
            except StimulatorError as exc:
                self.errors.append(str(exc))
            n += 1
            self._stop.wait(0.01)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join(2.0)


def test_control_socket_is_private(proc):
    mode = stat.S_IMODE(os.stat(proc.control_path).st_mode)
    assert mode == 0o600, oct(mode)
    assert proc.knob("status")["status"]["nmt"] == "PRE-OPERATIONAL"
    assert proc.knob("no-such-knob")["ok"] is False


def test_setpoints_arrive_exactly(driver, proc, faults):
    channels = [1, 2, 3, 4, 5, 6]
    driver.open(40.0, channels, timeout_s=3.0)
    for attempt in range(3):                    # a run cut by an overloaded machine (see until_stimulating)
        t_start = time.monotonic()
        values = {}
        try:
            for n in range(150):
                sps = [Setpoint(c, round((n * 7 + c * 13) % 1201 / 10, 1), 20 + 2 * ((n + c) % 241))
                       for c in channels]
                ack = driver._write(sps)
                assert ack.setpoints == tuple(sps)
                values[n] = sps
                time.sleep(0.005)
            break
        except StimulatorStoppedError:
            driver.stop()
            driver._reenable(40.0, channels)
    else:
        pytest.fail("the machine is too loaded: 3 runs cut short", pytrace=False)
    events = wait_for(lambda: (lambda ev: len(ev) >= 3 * 150 and ev)(
        [e for e in proc.events() if e["ev"] == "rx_setpoint" and e["t"] > t_start]),
        what="all setpoints in the node log")
    for pdo in (1, 2, 3):
        got = [e for e in events if e["pdo"] == pdo]
        assert len(got) == 150
        for n, e in enumerate(got):
            for ch, current_ma, pw_us, i_raw, pw_raw in e["channels"]:
                sp = values[n][ch - 1]
                # independent of the driver's encoder: the raw counts by hand, the mA/us by the EDS Factor
                assert (i_raw, pw_raw) == (round(sp.current_ma * 10), round(sp.pulse_width_us / 2))
                assert current_ma == pytest.approx(sp.current_ma, abs=1e-9) and pw_us == sp.pulse_width_us
        counters = [e["counter"] for e in got]
        assert all((b - a) & 0xFF == 1 for a, b in zip(counters, counters[1:]))
    # what the node pulsed at its SYNCs was always a setpoint the host sent, never anything else
    sent_vectors = {tuple(sp.current_ma for sp in sps) for sps in values.values()} | {(0.0,) * 6}
    pulses = [tuple(e["pulsed_ma"][:6]) for e in proc.events() if e["ev"] == "sync" and e["t"] > t_start]
    assert pulses and all(p in sent_vectors or all(
        p[2 * k:2 * k + 2] in {tuple(v[2 * k:2 * k + 2]) for v in sent_vectors} for k in range(3)) for p in pulses)


def _heartbeat_loss_run(proc, faults):
    """One run: stimulate, stop the host heartbeat; None when the machine broke the precondition."""
    faults.clear()
    drv = CanopenStimulator(parse_spec(f"slcan:{proc.port}:node={NODE}:settle_s=0"))
    drv.set_fault_callback(lambda m, kind=None: faults.append((time.monotonic(), m, kind)))
    try:
        t_open = time.monotonic()
        drv.open(40.0, [1, 2], timeout_s=3.0)
        with Writer(drv, [1, 2], lambda n, c: 20.0) as writer:
            wait_for(lambda: any(e["ev"] == "sync" and e["t"] > t_open and e["pulsed_ma"][0] == 20.0
                                 for e in proc.events()), what="pulses")
            t_inject = time.monotonic()
            gap_before = drv._producer.max_heartbeat_gap_s
            drv._producer.heartbeat_enabled = False                  # the host's heartbeat stops; SYNC goes on
            wait_for(lambda: any(e["ev"] == "fault" and e["t"] > t_open for e in proc.events()),
                     what="the node's fault")
            wait_for(lambda: faults, what="the host's fault callback")
        events = [e for e in proc.events() if e["t"] > t_open]
        early = [e for e in events if e["ev"] == "fault" and e["t"] < t_inject]
        if early or gap_before > CONSUMER_S / 2:
            return None                                            # overloaded machine: not a valid run
        return t_inject, events, list(faults), writer.sent
    finally:
        drv.close()


def test_host_heartbeat_loss_zeroes_the_node_within_100_ms(proc):
    """Retries (at most 3 runs) only when the host could not keep its own heartbeat before the injection."""
    faults = []
    for _ in range(3):
        run = _heartbeat_loss_run(proc, faults)
        if run is not None:
            break
    else:
        pytest.fail("the machine is too loaded: the host's heartbeat gaps exceeded 50 ms in 3 runs", pytrace=False)
    t_inject, events, faults, sent = run
    fault = [e for e in events if e["ev"] == "fault"][0]
    assert fault["name"] == "HOST_HEARTBEAT_LOST"
    last_hb = max(e["t"] for e in events if e["ev"] == "host_hb")
    zero = [e for e in events if e["ev"] == "output" and e["reason"] == "fault HOST_HEARTBEAT_LOST"]
    assert zero and zero[0]["currents_ma"] == [0.0] * 8
    # node time: zero 100 ms after the last heartbeat it received, within one heartbeat period
    assert CONSUMER_S <= zero[0]["t"] - last_hb <= CONSUMER_S + HB_PERIOD_S
    # and 100 ms +- one heartbeat period after the host stopped sending (same monotonic clock)
    assert CONSUMER_S - HB_PERIOD_S <= zero[0]["t"] - t_inject <= CONSUMER_S + HB_PERIOD_S
    assert all(p == 0.0 for e in events if e["ev"] == "sync" and e["t"] > zero[0]["t"] for p in e["pulsed_ma"])
    assert sent, "setpoints kept coming: it is the heartbeat that stopped the node"
    assert any("EMCY 0x8130" in m and "heartbeat" in m for _, m, _ in faults)


def test_node_emcy_reaches_the_host_as_a_fault(driver, proc, faults):
    driver.open(40.0, [1], timeout_s=3.0)
    with Writer(driver, [1], lambda n, c: 15.0) as writer:
        until_stimulating(driver, faults, [1], writer)
        reply = proc.knob("emcy", fault="output_stage")
        wait_for(lambda: [m for _, m, _ in faults if "EMCY 0x2300" in m], what="the host's fault callback")
        wait_for(lambda: writer.errors, what="a refused write")
    t_host, message, kind = [f for f in faults if "EMCY 0x2300" in f[1]][0]
    assert "electrodes" in message and f"node {NODE}" in message and kind == "stimulator_error"
    zero = [e for e in proc.events() if e["ev"] == "output" and e["reason"] == "fault OUTPUT_STAGE"]
    assert zero and zero[0]["t"] == pytest.approx(reply["t"], abs=0.002) and zero[0]["currents_ma"] == [0.0] * 8
    assert t_host > reply["t"]
    assert any("is stopped" in e and "EMCY 0x2300" in e for e in writer.errors)


@pytest.mark.parametrize("knob, on, fragment, kind", [
    ("heartbeat", False, "no heartbeat", "stimulator_silent"),         # the node stops sending its heartbeat
    ("silence", True, "no heartbeat", "stimulator_silent"),            # the node sends nothing at all
    ("bus_off", True, "no heartbeat", "stimulator_silent"),            # the node's CAN controller is off the bus
    ("adapter_bus_off", True, "is bus-off", "can_adapter_error"),      # the host's adapter is off the bus: BELL
])
def test_each_fault_knob_ends_in_zero_and_a_message(driver, proc, faults, knob, on, fragment, kind):
    driver.open(40.0, [1], timeout_s=3.0)
    with Writer(driver, [1], lambda n, c: 15.0):
        until_stimulating(driver, faults, [1])
        proc.knob(knob, on=on)
        message = wait_for(lambda: [m for _, m, k in faults if fragment in m and k == kind],
                           what=f"a {kind} fault with {fragment!r}")[0]
        assert f"node {NODE}" in message or proc.port in message
        if kind == "can_adapter_error":             # what the operator reads: the bus, not a garbled reply
            from alfs.stim.faults import FaultKind
            text = FaultKind(kind).message(message)
            assert "garbled" not in text and all(w in text for w in ("bus-off", "wiring", "termination", "bitrate"))
        # the node is at zero: by its own detection, or because the host stopped it (governor's job: stop)
        driver.stop()
        wait_for(lambda: proc.knob("status")["status"]["currents_ma"] == [0.0] * 8, what="zero at the node")


def test_adapter_vanishing_is_a_fault_and_close_does_not_hang(driver, proc, faults):
    driver.open(40.0, [1], timeout_s=3.0)
    with Writer(driver, [1], lambda n, c: 15.0):
        until_stimulating(driver, faults, [1])
        proc.knob("vanish")
        wait_for(lambda: [m for _, m, k in faults if ("stopped working" in m or "cannot send" in m)
                          and k == "port_gone"], what="the host's fault callback")
    t0 = time.monotonic()
    driver.close()
    assert time.monotonic() - t0 < 2.0


def test_error_replies_make_open_fail_with_a_clear_message(proc, driver):
    proc.knob("error_replies", on=True)
    with pytest.raises(StimulatorNackError) as err:
        driver.open(40.0, [1], timeout_s=2.0)
    assert "refused reading 0x1018sub2" in str(err.value) and proc.port in str(err.value)


def test_open_names_the_port_when_nothing_answers(tmp_path):
    with NodeProcess(NODE + 1, tmp_path) as other:                 # a node with another id on that adapter
        drv = CanopenStimulator(parse_spec(f"slcan:{other.port}:node={NODE}:settle_s=0"))
        with pytest.raises(StimulatorError) as err:
            drv.open(40.0, [1], timeout_s=0.5)
        assert f"node {NODE}" in str(err.value) and other.port in str(err.value) and "500000 bit/s" in str(err.value)
        drv.close()


def test_missing_port_is_a_clear_error(tmp_path):
    drv = CanopenStimulator(parse_spec(f"slcan:{tmp_path}/ttyACM9:node=5:settle_s=0"))
    with pytest.raises(StimulatorPortError, match="cannot open the CAN adapter slcan:.*ttyACM9"):
        drv.open(40.0, [1])


def test_the_module_runs_as_the_sim_stimulator_command_does(tmp_path):
    """`alfs sim-stimulator canopen` calls build_parser/run of alfs.sim.canopen_node; so does this."""
    import argparse
    import subprocess
    import sys

    from alfs.sim import canopen_node

    assert canopen_node.SIM_STIMULATOR_KIND == "canopen"
    parser = argparse.ArgumentParser()
    canopen_node.build_parser(parser)
    args = parser.parse_args(["--node", "7", "--link", str(tmp_path / "ttyCAN")])
    assert (args.node, args.link, args.exit_with_parent) == (7, str(tmp_path / "ttyCAN"), False)
    proc = subprocess.Popen([sys.executable, "-m", "alfs.sim.canopen_node", "--node", "7", "--link",
                             str(tmp_path / "ttyCAN"), "--exit-with-parent"], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        port = proc.stdout.readline().strip()
        hint = proc.stdout.readline().strip()
        assert port.startswith("/dev/pts/") and (tmp_path / "ttyCAN").resolve() == Path(port).resolve()
        assert f"canopen:slcan:{port}:node=7" in hint
        drv = CanopenStimulator(parse_spec(f"slcan:{tmp_path / 'ttyCAN'}:node=7:settle_s=0"))
        drv.open(40.0, [1], timeout_s=3.0)
        drv.close()
    finally:
        proc.stdin.close()                                          # the parent "ends": the node exits
        assert proc.wait(5) == 0
        proc.stdout.close()
        proc.stderr.close()
    assert not (tmp_path / "ttyCAN").exists(), "the link is removed at exit"
    with pytest.raises(SystemExit):
        parser.parse_args(["--node", "x"])
