"""What the simulated board sends while no host has its port open is lost, as over a real link (review
35525ed, finding 15): an HC-05 without an RFCOMM connection, or a USB-serial bridge whose port is closed,
drops the Uno's bytes; before, the harness queued up to 4 MiB (minutes of frames), so a session opened
after the simulator had run for 30 s re-tared on frames from 30 s before its prompt.

References: the harness's own simulated clock (`sim_time_us`, the time base of the firmware's micros())
against the device timestamps of the first frames the host receives, and the harness's counters.
"""
import subprocess
import sys
import time

import pytest

from alfs.link import SensorLink
from alfs.link.ports import PortInUseError
from alfs.protocol import SampleFrame
from alfs.sim.sensor import SimulatedSensor

FRAME_SLACK_US = 50_000     # a frame in flight when the host opened, and the harness's 1 ms poll step


def first_samples(link, n=20, timeout_s=10.0):
    got = []
    deadline = time.monotonic() + timeout_s
    while len(got) < n and time.monotonic() < deadline:
        rx = link.read(0.2)
        if rx is not None and isinstance(rx.frame, SampleFrame):
            got.append(rx.frame)
    assert len(got) == n, f"only {len(got)} samples"
    return got


def test_a_host_that_opens_late_gets_fresh_frames_only(product_elf):
    with SimulatedSensor(elf=product_elf, realtime=False) as sim:
        sim.wait_sim_time_us(20_000_000)               # 20 s of simulated time with nobody listening
        t_open_us = sim.sim_time_us()
        with SensorLink(sim.port, identify_on_connect=False) as link:
            samples = first_samples(link)
            uart = sim.stats()["uart"]
    assert min(f.t_us for f in samples) >= t_open_us - FRAME_SLACK_US
    assert uart["host_open"] == 1 and uart["last_open_us"] >= t_open_us
    assert uart["no_host_bytes"] > 20 * 80 * 10        # 20 s of samples at 80 SPS (>= 10 bytes each) were lost
    assert uart["host_opens"] == 1 and uart["tx_dropped"] == 0


def test_a_host_that_closes_leaves_nothing_for_the_next(product_elf):
    with SimulatedSensor(elf=product_elf, realtime=False) as sim:
        with SensorLink(sim.port, identify_on_connect=False) as link:
            first_samples(link, 5)
        sim.wait_sim_time_us(sim.sim_time_us() + 5_000_000)     # 5 s with the port closed
        t_reopen_us = sim.sim_time_us()
        with SensorLink(sim.port, identify_on_connect=False) as link:
            samples = first_samples(link)
            uart = sim.stats()["uart"]               # while the host holds the port
    assert min(f.t_us for f in samples) >= t_reopen_us - FRAME_SLACK_US
    assert uart["host_opens"] == 2 and uart["host_open"] == 1


def test_port_in_use_names_the_holder_not_the_simulator(product_elf):
    """Review 35525ed, finding 23: the message listed the harness (it held the pty's slave open) as a user."""
    with SimulatedSensor(elf=product_elf, realtime=False) as sim:
        holder = subprocess.Popen([sys.executable, "-c", "import serial, sys; s = serial.Serial(sys.argv[1], 57600, "
                                   "exclusive=True); print('OPEN', flush=True); sys.stdin.read()", sim.port],
                                  stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        try:
            assert holder.stdout.readline().strip() == "OPEN"
            with pytest.raises(PortInUseError) as ei:
                SensorLink(sim.port).open()
            msg = str(ei.value)
            assert f"pid {holder.pid} " in msg and "alfs-simuno" not in msg
            assert f"pid {sim._proc.pid} " not in msg
        finally:
            holder.stdin.close()
            holder.wait(10)
            holder.stdout.close()
