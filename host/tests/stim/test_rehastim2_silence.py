"""A silent RehaStim2 (campaign scenario stim_silence) is zeroed within the 100 ms budget with the driver's
default reply timeout (60 ms, justified in alfs.stim.rehastim2.DEFAULT_ACK_TIMEOUT_S), and a device that
answers as late as its documented average (20 ms) plus a USB-serial latency timer (16 ms) is never called
silent, also while two busy processes load the machine's cores. Times are the simulated device's own log
(CLOCK_MONOTONIC): the knob's time is when its silence began, its output event when the zero arrived."""
import dataclasses
import math
import subprocess
import sys
import threading
import time

import pytest

from alfs.sim.rehastim2 import SimulatedRehaStim2
from alfs.stim.faults import FaultKind
from alfs.stim.governor import Governor, GovernorState
from alfs.stim.rehastim2 import RehaStim2

BUDGET_S = 0.100


def fast(profile):
    return dataclasses.replace(profile, ramp_s=0.0, slew_ma_per_s=1e6)


def varying(k):
    """A new setpoint every tick (as in a push cycle): nothing is held, every command is written."""
    return {"AD": 0.6 + 0.3 * math.sin(k / 3.0), "PM": 0.6 + 0.3 * math.cos(k / 3.0)}


class Loop:
    """The session's loop in a thread: a command every 12 ms (80 Hz)."""

    def __init__(self, gov):
        self.gov, self.stop = gov, threading.Event()
        self.t = threading.Thread(target=self.run, daemon=True)

    def run(self):
        k = 0
        while not self.stop.is_set():
            self.gov.command(varying(k), time.monotonic())
            k += 1
            time.sleep(0.012)

    def __enter__(self):
        self.t.start()
        return self

    def __exit__(self, *exc):
        self.stop.set()
        self.t.join(2.0)


def test_a_silent_device_is_zeroed_within_the_budget_with_the_default_timeout(profile):
    with SimulatedRehaStim2() as dev:
        gov = Governor(fast(profile), RehaStim2(dev.port), install_exit_handlers=False)
        try:
            gov.open()
            gov.arm("silence test")
            with Loop(gov):
                time.sleep(0.5)
                assert gov.state is GovernorState.armed, gov.faults
                dev.command("silent on")
                t0 = time.monotonic()
                while gov.state is not GovernorState.fault and time.monotonic() - t0 < 2.0:
                    time.sleep(0.005)
            assert gov.faults and gov.faults[0].kind is FaultKind.stimulator_silent, gov.faults
            knob = [e for e in dev.events("knob") if e["command"] == "silent on"][-1]
            zero = dev.wait_for(lambda ev: [e for e in ev if e["ev"] == "output" and e["t_s"] >= knob["t_s"]
                                            and not e["stimulating"]], timeout_s=3.0)[0]
            assert zero["t_s"] - knob["t_s"] <= BUDGET_S, (
                f"zero {1e3 * (zero['t_s'] - knob['t_s']):.1f} ms after the silence began")
            assert "within 60 ms" in gov.faults[0].message
        finally:
            gov.close()


@pytest.fixture
def two_busy_cores():
    procs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(2)]
    try:
        yield
    finally:
        for p in procs:
            p.kill()
            p.wait()


def test_a_device_answering_in_its_average_time_plus_usb_latency_is_not_called_silent_under_load(
        profile, two_busy_cores):
    with SimulatedRehaStim2(latency_ms=36.0) as dev:
        gov = Governor(fast(profile), RehaStim2(dev.port), install_exit_handlers=False)
        try:
            gov.open()
            gov.arm("latency test")
            with Loop(gov):
                time.sleep(3.0)
            assert gov.state is GovernorState.armed, gov.faults
            assert gov.writes >= 3.0 / 0.1, f"only {gov.writes} updates confirmed in 3 s"
        finally:
            gov.close()
