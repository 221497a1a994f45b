"""A fault the CANopen node latched before this program opened it (review 35525ed, finding 4).

Only the faults the previous host's leaving causes (its heartbeat or SYNC stopped) are reset at open. An
output-stage (over-current, open electrode), internal or out-of-range fault stays latched: nothing is
stimulated, the operator is told what the node found and what to do, and only the operator's re-arm
resets it. The reference is the simulated node process's own log (it runs behind a simulated slcan
adapter on a pty, as a CANable is to the host): its state changes, fault resets and what it pulsed.
"""
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from alfs.errors import StimulatorStoppedError
from alfs.sim.canopen_node import NodeProcess
from alfs.stim.canopen_driver import CanopenStimulator, parse_spec
from alfs.stim import canopen_profile as P
from alfs.stim.stimulator import Setpoint
from stim_testkit import PROFILE_CURRENT
from stim_testkit import wait_for

NODE = 5
ALFS = [sys.executable, "-c", "import sys; from alfs.cli import main; sys.exit(main())"]


@pytest.fixture
def proc(tmp_path):
    with NodeProcess(NODE, tmp_path) as p:
        yield p


def new_driver(proc):
    return CanopenStimulator(parse_spec(f"slcan:{proc.port}:node={NODE}:settle_s=0"))


def stimulate(drv, current_ma=12.0, channel=1):
    """One setpoint per 10 ms until the node has pulsed it (the governor's tick, briefly)."""
    deadline = time.monotonic() + 3.0
    while time.monotonic() < deadline:
        drv._write([Setpoint(channel, current_ma, 300)])
        time.sleep(0.01)
        if drv.status().stimulating:
            return
    raise AssertionError("the node never pulsed")


def pulses_after(proc, t):
    return [e["pulsed_ma"] for e in proc.events() if e["ev"] == "sync" and e["t"] > t and any(e["pulsed_ma"])]


def resets_after(proc, t):
    return [e for e in proc.events() if e["ev"] == "state" and e.get("cause") == "fault reset" and e["t"] > t]


def latch(proc, fault):
    """A previous program stimulates, the node latches `fault` (its EMCY knob), the program exits."""
    first = new_driver(proc)
    first.open(40.0, [1], timeout_s=3.0)
    stimulate(first)
    proc.knob("emcy", fault=fault)
    wait_for(lambda: proc.knob("status")["status"]["fault"] == fault.upper(), what="the latched fault")
    first.close()
    time.sleep(0.15)          # the host heartbeat is gone now too: the first fault is kept (first cause)
    assert proc.knob("status")["status"]["fault"] == fault.upper()


@pytest.mark.parametrize("fault", ["output_stage", "internal", "setpoint_out_of_range"])
def test_a_node_fault_is_not_reset_by_the_next_open(proc, fault):
    latch(proc, fault)
    t_open = time.monotonic()
    drv = new_driver(proc)
    try:
        drv.open(40.0, [1], timeout_s=3.0)
        code = P.FaultCode[fault.upper()]
        message = drv.status().fault
        assert message is not None and f"fault 0x{int(code):04X} latched" in message
        assert P.FAULTS[code].action in message and drv.fault_at_open == message
        with pytest.raises(StimulatorStoppedError) as ei:
            drv._write([Setpoint(1, 12.0, 300)])
        assert str(ei.value) == message
        drv._write([Setpoint(1, 0.0, 300)])                      # zeros always pass
        time.sleep(0.2)
        # the node's own record: still latched, never reset, nothing pulsed
        assert proc.knob("status")["status"]["fault"] == fault.upper()
        assert not resets_after(proc, t_open) and not pulses_after(proc, t_open)
        # the operator re-arms (the governor calls _reenable): now it is reset and pulses
        t_rearm = time.monotonic()
        drv._reenable(40.0, [1], timeout_s=3.0)
        assert drv.status().fault is None and drv.fault_at_open is None
        stimulate(drv, 9.0)
        assert len(resets_after(proc, t_rearm)) == 1
        assert pulses_after(proc, t_rearm) and all(p[0] == 9.0 for p in pulses_after(proc, t_rearm))
    finally:
        drv.close()


def test_a_fault_the_previous_host_left_is_reset_at_open(proc):
    """A program that ends stops its heartbeat: the node latches HOST_HEARTBEAT_LOST, which the next open
    resets by itself (the node's record shows the reset) and stimulation works without any re-arm."""
    first = new_driver(proc)
    first.open(40.0, [1], timeout_s=3.0)
    stimulate(first)
    first.close()
    wait_for(lambda: proc.knob("status")["status"]["fault"] == "HOST_HEARTBEAT_LOST", what="heartbeat fault")
    from alfs.stim.canopen_driver import AUTO_RESET_FAULTS
    assert P.FaultCode.HOST_HEARTBEAT_LOST in AUTO_RESET_FAULTS and P.FaultCode.SYNC_LOST in AUTO_RESET_FAULTS
    t_open = time.monotonic()
    drv = new_driver(proc)
    try:
        drv.open(40.0, [1], timeout_s=3.0)
        assert drv.status().fault is None and drv.fault_at_open is None
        stimulate(drv, 7.0)
        assert len(resets_after(proc, t_open)) == 1 and pulses_after(proc, t_open)
    finally:
        drv.close()


def test_stim_check_refuses_to_stimulate_on_a_latched_electrode_fault(proc, tmp_path):
    """The review's run: an electrode fault latched, then `alfs stim-check` with + + + x. Before the fix the
    node was reset at open and pulsed 1, 2, 3 mA."""
    latch(proc, "output_stage")
    person = tmp_path / "person.toml"
    shutil.copy(PROFILE_CURRENT, person)
    keys = tmp_path / "keys.txt"
    keys.write_text("+++x")
    t_start = time.monotonic()
    r = subprocess.run([*ALFS, "stim-check", "--profile", str(person), "--stimulator",
                        f"canopen:slcan:{proc.port}:node={NODE}:settle_s=0", "--channels", "2", "--keys", str(keys),
                        "--operator", "test clinician"], capture_output=True, text=True, timeout=120)
    out = r.stdout + r.stderr
    assert r.returncode == 3, out
    assert "fault 0x0007 latched" in out and "check the electrodes" in out
    assert not pulses_after(proc, t_start) and not resets_after(proc, t_start)
    assert proc.knob("status")["status"]["fault"] == "OUTPUT_STAGE"
    assert person.read_text() == Path(PROFILE_CURRENT).read_text()           # nothing measured, nothing written
