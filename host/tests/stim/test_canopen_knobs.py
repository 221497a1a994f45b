"""The simulated CANopen node's reply-delay and corrupt-bytes knobs, end to end: the governor drives the
node process over python-can's slcan on the simulated adapter's pty, the knob is turned while it
stimulates, and the node's own log and clock (CLOCK_MONOTONIC, shared with the host) say when it zeroed.

Each test fails when its knob does nothing: the harmless delay is measured (TPDO1 arrivals against
the node's SYNC times), the others need the fault the knob causes. Bounds are those of the existing
CANopen tests: zero at the node within the node's consumer time (100 ms) plus one host heartbeat period.
"""
import threading
import time
from contextlib import contextmanager
from dataclasses import replace

import pytest

from alfs.errors import StimulatorSilentError
from alfs.sim.canopen_node import NodeProcess
from alfs.stim import canopen_profile as P
from alfs.stim.canopen_driver import CanopenStimulator, _make_slcan_bus, parse_spec
from alfs.stim.faults import FaultKind
from alfs.stim.governor import Governor, GovernorState, fault_kind_for
from alfs.stim.profile import load_profile
from stim_testkit import PROFILE_CURRENT, wait_for

NODE = 5
TICK_S = 0.0125                                             # the control loop, ~80 Hz
ACTS = {"AD": 0.8, "PM": 0.8}                               # channels 1 and 3
ZERO_WITHIN_S = P.HEARTBEAT_CONSUMER_MS / 1000 + P.HOST_HEARTBEAT_PERIOD_S
ZEROS = [0.0] * P.N_CHANNELS


class Loop:
    """The control loop: `gov.command` every tick from a thread, as a session does."""

    def __init__(self, gov):
        self.gov = gov
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self):
        while not self._stop.is_set():
            self.gov.command(ACTS, time.monotonic())
            self._stop.wait(TICK_S)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join(2.0)


def pulsing_since(proc, t_s):
    """Node SYNCs after node time `t_s` at which it pulsed."""
    return [e for e in proc.events() if e["ev"] == "sync" and e["t"] > t_s and any(e["pulsed_ma"])]


def zeros_since(proc, t_s):
    return [e for e in proc.events() if e["ev"] == "output" and e["t"] > t_s and e["currents_ma"] == ZEROS]


@contextmanager
def stimulating(tmp_path):
    """A node process and an armed governor on it over slcan, pulsing with no fault. A run the machine
    cut before the knob (governor faulted while warming up: host heartbeat or SYNC starved) is
    repeated, 3 tries, so that what follows tests the knob only."""
    profile = replace(load_profile(PROFILE_CURRENT), ramp_s=0.05)
    for attempt in range(3):
        with NodeProcess(NODE, tmp_path / str(attempt)) as proc:
            drv = CanopenStimulator(parse_spec(f"slcan:{proc.port}:node={NODE}:settle_s=0"))
            gov = Governor(profile, drv, install_exit_handlers=False)
            with gov, Loop(gov):
                gov.arm("test: CANopen knob")
                t_arm = time.monotonic()
                try:
                    wait_for(lambda: len(pulsing_since(proc, t_arm)) >= 5, timeout_s=3.0, what="pulses")
                except AssertionError:
                    pass
                if gov.state is GovernorState.armed and not gov.faults and pulsing_since(proc, t_arm):
                    yield proc, gov, drv
                    return
    pytest.fail("the machine is too loaded: no clean stimulation in 3 tries", pytrace=False)


def governor_fault(gov, kind):
    return wait_for(lambda: [f for f in gov.faults if f.kind is kind], what=f"a {kind.value} fault")[0]


def assert_zero_at_the_node(proc, t_knob):
    zero = wait_for(lambda: zeros_since(proc, t_knob), what="zero at the node")[0]
    assert zero["t"] - t_knob <= ZERO_WITHIN_S, f"zero {1000 * (zero['t'] - t_knob):.0f} ms after the knob"
    wait_for(lambda: proc.knob("status")["status"]["currents_ma"] == ZEROS, what="the node still at zero")
    assert not pulsing_since(proc, zero["t"]), "pulses after the zero"


# -- delay replies --------------------------------------------------------------------------------------
def test_a_small_reply_delay_is_harmless_and_really_delays(tmp_path):
    with stimulating(tmp_path) as (proc, gov, drv):
        arrivals = []
        drv._network.subscribe(P.cob_tpdo(1, NODE), lambda can_id, data, ts: arrivals.append(time.monotonic()))
        t_knob = proc.knob("delay", delay_ms=5)["t"]
        time.sleep(0.8)
        t_end = time.monotonic()
        assert gov.state is GovernorState.armed and not gov.faults, gov.faults
        pulses = pulsing_since(proc, t_knob + 0.1)
        assert len(pulses) >= 10, "stimulation went on"
        assert drv.status().last_ack_host_s > t_end - 0.2, "the host still hears the node's acknowledgements"
        assert proc.knob("status")["status"]["delayed_frames"] > 0
    syncs = sorted(e["t"] for e in proc.events() if e["ev"] == "sync")
    # each TPDO1 leaves the node at its SYNC: its latency is its arrival minus the last SYNC before it
    latencies = [a - max(t for t in syncs if t < a) for a in arrivals if t_knob + 0.05 < a < t_end]
    assert len(latencies) >= 10
    assert min(latencies) >= 0.005 - 1e-4, f"TPDO1 {1000 * min(latencies):.2f} ms after its SYNC: not delayed"


def test_a_reply_delay_beyond_the_heartbeat_timeout_is_a_silent_fault_and_zero(tmp_path):
    with stimulating(tmp_path) as (proc, gov, drv):
        t_knob = proc.knob("delay", delay_ms=300)["t"]    # > the host's 60 ms node-heartbeat timeout
        fault = governor_fault(gov, FaultKind.stimulator_silent)
        assert "no heartbeat" in fault.detail and f"node {NODE}" in fault.detail and proc.port in fault.detail
        assert "Check power and cable" in fault.detail and "Re-arm" in fault.message
        assert_zero_at_the_node(proc, t_knob)


def test_a_reply_delay_beyond_the_sdo_timeout_fails_open_and_nothing_stimulates(tmp_path):
    """1.5 s: beyond the SDO client's 2 x 0.5 s (the node's heartbeat, late, still arrives within open's 3 s)."""
    with NodeProcess(NODE, tmp_path) as proc:
        proc.knob("delay", delay_ms=1500)
        drv = CanopenStimulator(parse_spec(f"slcan:{proc.port}:node={NODE}:settle_s=0"))
        try:
            with pytest.raises(StimulatorSilentError) as err:
                drv.open(40.0, [1], timeout_s=3.0)
        finally:
            drv.close()
        assert "did not answer reading 0x1018sub2" in str(err.value) and proc.port in str(err.value)
        assert fault_kind_for(err.value) is FaultKind.stimulator_silent
        assert "Check that the stimulator is on" in FaultKind.stimulator_silent.message(str(err.value))
        status = proc.knob("status")["status"]
        assert status["state"] != "enabled" and status["currents_ma"] == ZEROS
        assert not pulsing_since(proc, 0.0)


# -- corrupt bytes --------------------------------------------------------------------------------------
@pytest.mark.parametrize("corruption", [
    {"burst_bytes": 200, "seed": 1},                        # a burst: every byte of the next 200 spoiled
    {"byte_fraction": 0.01, "seed": 2},                     # sustained noise: 1 byte in 100, until cleared
], ids=["burst", "fraction"])
def test_corrupt_bytes_are_a_corrupt_fault_and_zero(tmp_path, corruption):
    with stimulating(tmp_path) as (proc, gov, drv):
        t_knob = proc.knob("corrupt", **corruption)["t"]
        fault = governor_fault(gov, FaultKind.stimulator_corrupt)
        assert "not slcan" in fault.detail and proc.port in fault.detail
        assert "check the cable" in fault.detail and "Check the USB/CAN cable" in fault.message
        assert_zero_at_the_node(proc, t_knob)
        assert proc.knob("status")["adapter_corrupted_bytes"] > 0
        # no other fault kind stopped it: a garbled line is never read as "the adapter is gone"
        assert all(f.kind in (FaultKind.stimulator_corrupt, FaultKind.stimulator_error, FaultKind.stimulator_silent)
                   for f in gov.faults), gov.faults


def test_the_driver_drops_and_reports_garbled_slcan_lines():
    """What python-can alone would do with these: a frame with 1 of its 8 data bytes, trailing junk
    ignored, and after a non-ASCII byte every later line failing (its buffer kept): "adapter gone"."""
    garbled = []
    bus = _make_slcan_bus("loop://", 500_000, 0.0, lambda: None, garbled.append)
    try:
        bus.serialPortOrig.reset_input_buffer()            # the loop echoes python-can's own C/S6/O
        bus._buffer.clear()
        for line in (b"t18581122\r", b"t7051055\r", b"t7\xb05105\r", b"t7051\x07", b"t705105\r"):
            bus.serialPortOrig.write(line)
        msg = bus.recv(0.5)                                 # the garbled lines are passed over, not made frames
        assert msg is not None and msg.arbitration_id == 0x705 and bytes(msg.data) == b"\x05"
        assert bus.recv(0.05) is None
        assert len(garbled) == 4 and all(isinstance(e, ValueError) for e in garbled)
        assert "DLC 8 but 4 hex digits" in str(garbled[0]) and "DLC 1 but 3 hex digits" in str(garbled[1])
    finally:
        bus.shutdown()
