"""The CAN adapter's port is held by one program at a time (the hazard of review 35525ed finding 8, on the
CANopen driver): a second program is refused before python-can sends the adapter anything. Reference: the
simulated adapter's own count of the slcan commands it received, and the node's log."""
import subprocess
import sys
import time

import pytest

from alfs.errors import StimulatorPortError
from alfs.sim.canopen_node import NodeProcess
from alfs.stim.canopen_driver import CanopenStimulator, parse_spec
from alfs.stim.stimulator import Setpoint

NODE = 5
HOLDER = """
import sys, time
from alfs.stim.canopen_driver import CanopenStimulator, parse_spec
drv = CanopenStimulator(parse_spec(sys.argv[1]))
drv.open(40.0, [1], timeout_s=5.0)
print("OPEN", flush=True)
sys.stdin.read()
drv.close()
"""


@pytest.fixture
def proc(tmp_path):
    with NodeProcess(NODE, tmp_path) as p:
        yield p


def spec(proc):
    return f"slcan:{proc.port}:node={NODE}:settle_s=0"


def test_a_second_program_is_refused_before_it_talks_to_the_adapter(proc):
    holder = subprocess.Popen([sys.executable, "-c", HOLDER, spec(proc)], stdin=subprocess.PIPE,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "OPEN", holder.stderr.read() if holder.poll() is not None else ""
        t_attempt = time.monotonic()
        with pytest.raises(StimulatorPortError) as ei:
            CanopenStimulator(parse_spec(spec(proc))).open(40.0, [1], timeout_s=2.0)
        msg = str(ei.value)
        assert "in use by another program" in msg and f"pid {holder.pid}" in msg and proc.port in msg
        time.sleep(0.3)
        # the node's record: no NMT command and no fault since (a second program would have sent NMT
        # pre-operational first, after python-can closed and reopened the adapter's CAN channel)
        assert not [e for e in proc.events() if e["ev"] in ("nmt", "fault") and e["t"] >= t_attempt]
        status = proc.knob("status")["status"]
        assert status["state"] == "enabled" and status["fault"] == "NONE"
    finally:
        holder.stdin.close()
        holder.wait(10)
        holder.stdout.close()
        holder.stderr.close()


def test_the_port_is_free_again_after_close(proc):
    for current_ma in (4.0, 5.0):
        drv = CanopenStimulator(parse_spec(spec(proc)))
        drv.open(40.0, [1], timeout_s=3.0)
        drv._write([Setpoint(1, current_ma, 300)])
        drv.close()
    got = [e["channels"][0][1] for e in proc.events() if e["ev"] == "rx_setpoint" and e["channels"][0][1] > 0]
    assert got == [4.0, 5.0]
