"""The RehaStim2's port: opened by one program at a time, reopened after a client closed it, and a message
that says what to check when it cannot be opened (review 35525ed, findings 8 and 16).

The reference for what reached the device is the simulated RehaStim2's own log (an independent
implementation of the device side, in its own process).
"""
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from alfs.errors import StimulatorPortError
from alfs.sim.rehastim2 import SimulatedRehaStim2
from alfs.stim.rehastim2 import RehaStim2
from alfs.stim.stimulator import Setpoint

HERE = Path(__file__).resolve().parent
ACK_S = 1.0            # a loaded shared machine (see test_rehastim2_sim.py)


@pytest.fixture
def device():
    with SimulatedRehaStim2() as dev:
        yield dev


def updates(dev):
    """Non-zero currents of channel 1 in the StartChannelListMode commands the device received, in order."""
    return [e["channels"][0]["current_ma"] for e in dev.events("rx")
            if e["cmd"] == "StartChannelListMode" and e["channels"][0]["current_ma"] > 0]


def test_a_new_client_connects_after_one_closed(device):
    """Session, then stim-check, then another session on one device: each open works (the real device's
    USB-serial port can be reopened; a pty at 460800 8E1 could not until the simulator reset its speed)."""
    for current_ma in (5, 6, 7):
        drv = RehaStim2(device.port, ack_timeout_s=ACK_S)
        drv.open(40.0, [1, 2], timeout_s=5.0)
        ack = drv._write([Setpoint(1, current_ma, 200), Setpoint(2, 0, 200)])
        assert ack.setpoints[0].current_ma == current_ma
        drv.close()
    assert updates(device) == [5, 6, 7]
    assert device.state()["line_resets"] >= 3


def test_a_second_program_is_refused_and_the_first_is_not_disturbed(device):
    """Two programs on one RehaStim2 would overwrite each other's zero: the second open is refused, naming
    the holder, before it sends or flushes anything."""
    proc = subprocess.Popen([sys.executable, str(HERE / "stim_host_process.py"), device.port, "wait", str(ACK_S)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()
        assert line.strip() == "STIMULATING", proc.stderr.read() if proc.poll() is not None else line
        connected_before = len(device.events("connected"))
        t_attempt = time.monotonic()
        with pytest.raises(StimulatorPortError) as ei:
            RehaStim2(device.port, ack_timeout_s=ACK_S).open(40.0, [1], timeout_s=2.0)
        msg = str(ei.value)
        assert "in use by another program" in msg and f"pid {proc.pid}" in msg and device.port in msg
        assert f"pid {device._proc.pid} " not in msg        # not the simulator holding the pty's other end
        time.sleep(0.5)
        # the device's record: no new connection, and the first program kept stimulating throughout
        assert len(device.events("connected")) == connected_before
        after = [e for e in device.events("output") if e["t_s"] >= t_attempt]
        assert after and all(e["stimulating"] for e in after)
        assert not [e for e in device.events() if e["ev"] == "watchdog_lapse" and e["t_s"] >= t_attempt]
    finally:
        proc.terminate()
        proc.wait(10)
        for stream in (proc.stdout, proc.stderr):
            stream.close()


def test_the_same_port_twice_in_one_program(device):
    first = RehaStim2(device.port, ack_timeout_s=ACK_S)
    first.open(40.0, [1], timeout_s=5.0)
    try:
        with pytest.raises(StimulatorPortError, match="already open in this program"):
            RehaStim2(device.port, ack_timeout_s=ACK_S).open(40.0, [1], timeout_s=2.0)
    finally:
        first.close()


def test_pysciencemode_opens_through_the_exclusive_hook(device):
    import pysciencemode.sciencemode as sciencemode
    from alfs.stim.rehastim2 import _ExclusiveSerial

    drv = RehaStim2(device.port, ack_timeout_s=ACK_S)
    drv.open(40.0, [1], timeout_s=5.0)
    try:
        assert isinstance(sciencemode.serial, _ExclusiveSerial)
        assert drv._client.port.raw.exclusive is True
    finally:
        drv.close()


@pytest.mark.parametrize("port, expected", [
    ("/dev/alfs-no-such-port", "no such port"),
    ("/dev/null", "refused the RehaStim2's line settings (460800 baud, 8E1)"),
])
def test_a_port_that_cannot_be_opened_says_what_to_check(port, expected):
    with pytest.raises(StimulatorPortError) as ei:
        RehaStim2(port).open(40.0, [1], timeout_s=0.3)
    msg = str(ei.value)
    assert expected in msg and port in msg
    if port == "/dev/null":
        assert f"Is {port} a serial port" in msg


def test_a_port_without_permission_says_so(tmp_path):
    if os.geteuid() == 0:
        pytest.skip("root opens any file")
    path = tmp_path / "ttyNOPE"
    path.write_text("")
    path.chmod(0)
    with pytest.raises(StimulatorPortError, match="permission denied; add yourself to the group"):
        RehaStim2(str(path)).open(40.0, [1], timeout_s=0.3)
