"""The governor on the in-process simulated stimulator, with an injected clock and no threads (the
writer and watchdog steps are called by the test), plus a few tests with the real threads.

References: the caps, ramp and slew values below are hand calculations from the example profile
(profiles/sim_participant.toml) and the formulas of docs/stimulation.md; what the simulated device
received (its own log) is what is checked, not the governor's own return values alone.
"""
import dataclasses
import threading
import time

import pytest

from alfs.errors import (ConfigError, StimulatorCorruptError, StimulatorError, StimulatorNackError,
                         StimulatorPortError, StimulatorSilentError)
from alfs.stim.faults import FaultKind
from alfs.stim.governor import Governor, GovernorState
from alfs.stim.sim import SimStimulator

FULL = {"AD": 1.0, "PD": 1.0, "PM": 1.0, "LBB": 1.0, "LOTB": 1.0, "LATB": 1.0}


def make(profile, clock, **kw):
    sim = SimStimulator(clock)
    gov = Governor(profile, sim, clock=clock, threads=False, install_exit_handlers=False, **kw)
    gov.open()
    return gov, sim


def fast(profile):
    """The example profile without ramp and with a slew limit that never binds."""
    return dataclasses.replace(profile, ramp_s=0.0, slew_ma_per_s=1e6)


def currents(setpoints):
    return [s.current_ma for s in setpoints]


def step(gov, clock, acts, dt=0.011):
    clock.advance(dt)
    cmd = gov.command(acts, clock.t)
    gov._service_writer()
    return cmd


def test_starts_disarmed_and_sends_nothing_until_armed(profile, clock):
    gov, sim = make(profile, clock)
    assert gov.state is GovernorState.disarmed
    cmd = step(gov, clock, FULL)
    assert cmd.state is GovernorState.disarmed and max(currents(cmd.governed)) == 0.0
    assert [r.what for r in sim.received] == ["open"]
    assert max(r.max_current_ma for r in sim.received) == 0.0


def test_arming_needs_a_reason(profile, clock):
    gov, _ = make(profile, clock)
    with pytest.raises(ConfigError, match="arming needs a reason"):
        gov.arm("  ")
    assert gov.state is GovernorState.disarmed


def test_watchdog_setting_limits(profile):
    for w in (0.0, -0.1, 0.26, float("nan")):
        with pytest.raises(ConfigError, match=r"watchdog_s = .*expected a time in s, > 0 and <= 0.25"):
            Governor(profile, SimStimulator(), watchdog_s=w, install_exit_handlers=False, threads=False)


def test_caps_from_profile_charge_and_device(profile, clock):
    gov, sim = make(fast(profile), clock)
    # hand calculation: ch3 PM max comfortable 50 mA but 13.5 uC / 300 us = 45 mA; ch1 14 uC/300 us = 46.7 > 45
    assert gov.caps == {1: (45.0, "max_comfortable"), 2: (48.0, "max_comfortable"), 3: (45.0, "charge"),
                        4: (35.0, "max_comfortable"), 5: (40.0, "max_comfortable"), 6: (38.0, "max_comfortable")}
    gov.arm("test")
    cmd = step(gov, clock, FULL)
    assert currents(cmd.governed) == [45.0, 48.0, 45.0, 35.0, 40.0, 38.0]
    assert currents(sim.received[-1].setpoints) == [45.0, 48.0, 45.0, 35.0, 40.0, 38.0]
    assert {(c.channel, c.reason) for c in cmd.clamps} == {(3, "charge")}
    assert [s.pulse_width_us for s in cmd.governed] == [300.0] * 6
    assert max(s.current_ma * s.pulse_width_us / 1000 for s in sim.received[-1].setpoints[2:3]) <= 13.5


def test_mapping_and_quantisation_towards_previous_value(profile, clock):
    gov, sim = make(fast(profile), clock)
    gov.arm("test")
    # AD: 18 + (0.5 - 0.02)/0.98 * 27 = 31.224... -> 31 mA on the 1 mA grid (floor when rising)
    cmd = step(gov, clock, {"AD": 0.5})
    assert cmd.requested[0] == pytest.approx(18 + 0.48 / 0.98 * 27)
    assert cmd.governed[0].current_ma == 31.0
    assert currents(sim.received[-1].setpoints) == [31.0, 0, 0, 0, 0, 0]
    # below the dead band: zero at once
    assert step(gov, clock, {"AD": 0.019}).governed[0].current_ma == 0.0


def test_start_ramp(profile, clock):
    p = dataclasses.replace(profile, slew_ma_per_s=1e6)   # ramp 2 s
    gov, sim = make(p, clock)
    gov.arm("test")
    cmd = step(gov, clock, FULL, dt=0.5)      # a quarter of the ramp: caps x 0.25, floored
    assert currents(cmd.governed) == [11.0, 12.0, 11.0, 8.0, 10.0, 9.0]
    assert all(c.reason == "ramp" for c in cmd.clamps if c.channel != 3)
    cmd = step(gov, clock, FULL, dt=1.5)      # ramp done
    assert currents(cmd.governed) == [45.0, 48.0, 45.0, 35.0, 40.0, 38.0]


def test_slew_limit_both_ways_and_zero_at_once(profile, clock):
    p = dataclasses.replace(profile, ramp_s=0.0)   # slew 250 mA/s
    gov, sim = make(p, clock)
    gov.arm("test")
    cmd = step(gov, clock, {"AD": 1.0}, dt=0.02)   # 250 * 0.02 = 5 mA
    assert cmd.governed[0].current_ma == 5.0 and cmd.clamps[0].reason == "slew"
    for _ in range(20):
        cmd = step(gov, clock, {"AD": 1.0}, dt=0.02)
    assert cmd.governed[0].current_ma == 45.0
    cmd = step(gov, clock, {"AD": 0.3}, dt=0.02)   # wants 25.7 mA: slew down to 40 mA
    assert cmd.governed[0].current_ma == 40.0 and cmd.clamps[0].reason == "slew"
    cmd = step(gov, clock, {"AD": 0.0}, dt=0.001)  # to zero: at once, no ramp down
    assert cmd.governed[0].current_ma == 0.0 and not cmd.clamps
    assert sim.received[-1].setpoints[0].current_ma == 0.0


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -0.01, 1.5, "0.3", None, True])
def test_invalid_activation_zeroes_everything_and_latches(profile, clock, bad):
    gov, sim = make(fast(profile), clock)
    gov.arm("test")
    step(gov, clock, FULL)
    cmd = step(gov, clock, {"AD": 0.5, "PM": bad})
    assert gov.state is GovernorState.fault
    assert cmd.fault is not None and cmd.fault.kind is FaultKind.invalid_command
    assert "channel 3 (PM): activation" in cmd.fault.detail
    assert max(currents(cmd.governed)) == 0.0
    assert sim.received[-1].what == "stop" and max(currents(sim.received[-1].setpoints)) == 0.0
    # latched: valid commands stay at zero, nothing is written
    n = len(sim.received)
    assert max(currents(step(gov, clock, FULL).governed)) == 0.0
    assert len(sim.received) == n
    # the operator re-arms: faults cleared, the device re-opened, ramp from zero
    gov.arm("operator: checked the controller")
    assert gov.faults == () and sim.received[-1].what == "open"
    assert max(currents(step(gov, clock, FULL).governed)) > 0


def test_invalid_inputs_of_other_shapes(profile, clock):
    gov, _ = make(fast(profile), clock)
    gov.arm("t")
    assert step(gov, clock, {"BIC": 0.2}).fault.kind is FaultKind.invalid_command
    gov.arm("t")
    assert "expected 6 activations" in step(gov, clock, [0.1, 0.2]).fault.detail
    gov.arm("t")
    cmd = step(gov, clock, [0.1, 0.2, 0.3, 0.4, 0.5, float("nan")])
    assert cmd.fault.kind is FaultKind.invalid_command and "LATB" in cmd.fault.detail
    gov.arm("t")
    assert step(gov, clock, [0.1, 0.2, 0.3, 0.4, 0.5, 0.6]).fault is None


def test_intensity_commands_are_governed_too(profile, clock):
    gov, sim = make(fast(profile), clock)
    gov.arm("t")
    cmd = gov.command_intensities({1: 80.0, 4: 20.0}, clock.advance(0.01))
    assert currents(cmd.governed) == [45.0, 0, 0, 20.0, 0, 0]
    assert cmd.clamps[0].reason == "max_comfortable"
    cmd = gov.command_intensities({2: 131.0}, clock.advance(0.01))   # above the device limit: a fault
    assert cmd.fault.kind is FaultKind.invalid_command and "0-130 mA" in cmd.fault.detail
    gov.arm("t")
    assert gov.command_intensities({7: 1.0}, clock.advance(0.01)).fault.kind is FaultKind.invalid_command


def test_watchdog_zeroes_and_stops_within_its_period(profile, clock):
    gov, sim = make(fast(profile), clock)
    gov.arm("t")
    step(gov, clock, FULL)
    t_last = clock.t
    # the watchdog thread checks every check_s (10 ms for a 100 ms watchdog)
    assert gov.check_s == pytest.approx(0.01)
    while clock.t < t_last + gov.watchdog_s - 1e-9:
        clock.advance(gov.check_s)
        gov._service_watchdog()
    assert gov.state is GovernorState.fault and gov.faults[0].kind is FaultKind.watchdog
    stop = [r for r in sim.received if r.what == "stop"][-1]
    assert t_last < stop.t_s <= t_last + gov.watchdog_s + 1e-9
    assert max(currents(sim.output_at(t_last + gov.watchdog_s))) == 0.0


@pytest.mark.parametrize("phase", [0.0, 0.3, 0.7, 0.999])
def test_watchdog_stop_leaves_its_delivery_margin_at_any_phase_of_its_checks(profile, clock, phase):
    """Whatever the phase of the watchdog's checks against the last command, the stop goes out by
    watchdog_s - stop_margin_s (10 ms left for a late check and the stop's way to the device), so the zero at
    the device is within the watchdog's time. (With a 20 ms period and no margin the fault campaign measured
    100.3 ms for a 100 ms watchdog.)"""
    gov, sim = make(fast(profile), clock)
    gov.arm("t")
    step(gov, clock, FULL)
    t_last = clock.t
    assert gov.stop_margin_s == pytest.approx(0.01)
    clock.advance(phase * gov.check_s)
    while gov.state is not GovernorState.fault and clock.t < t_last + 1.0:
        gov._service_watchdog()
        clock.advance(gov.check_s)
    stop = [r for r in sim.received if r.what == "stop"][-1]
    assert stop.t_s - t_last <= gov.watchdog_s - gov.stop_margin_s + 1e-9
    assert stop.t_s - t_last >= gov.watchdog_s - gov.check_s - gov.stop_margin_s - 1e-9   # not early


def test_watchdog_quiet_while_commands_flow_or_disarmed(profile, clock):
    gov, sim = make(fast(profile), clock)
    for _ in range(50):          # disarmed: no commands needed
        clock.advance(0.05)
        assert gov._service_watchdog() is None
    gov.arm("t")
    for _ in range(200):         # commands every 75 ms (< watchdog - check - stop margin = 80 ms)
        step(gov, clock, FULL, dt=0.075)
        assert gov._service_watchdog() is None
    assert gov.state is GovernorState.armed


@pytest.mark.parametrize("error, kind", [
    (StimulatorNackError("RehaStim2 on /dev/x: parameter error"), FaultKind.stimulator_nack),
    (StimulatorSilentError("RehaStim2 on /dev/x: no reply"), FaultKind.stimulator_silent),
    (StimulatorCorruptError("RehaStim2 on /dev/x: bad CRC"), FaultKind.stimulator_corrupt),
    (StimulatorPortError("RehaStim2 on /dev/x: port gone"), FaultKind.port_gone),
    (StimulatorError("something else"), FaultKind.stimulator_error),
    (RuntimeError("bug in a driver"), FaultKind.exception),
])
def test_driver_errors_become_faults(profile, clock, error, kind):
    gov, sim = make(fast(profile), clock)
    gov.arm("t")
    step(gov, clock, FULL)
    sim.fail_next(error)
    step(gov, clock, FULL)
    assert gov.state is GovernorState.fault and gov.faults[0].kind is kind
    assert str(error) in gov.faults[0].message and "What to do:" in gov.faults[0].message
    assert sim.received[-1].what == "stop"


def test_device_reported_fault(profile, clock):
    gov, sim = make(fast(profile), clock)
    gov.arm("t")
    step(gov, clock, FULL)
    sim.report_fault("electrode error on channel 2", "stimulator_error")
    assert gov.state is GovernorState.fault and gov.faults[0].kind is FaultKind.stimulator_error
    sim.report_fault("odd", "no_such_kind")
    assert gov.faults[-1].kind is FaultKind.stimulator_error


def test_pause_resume_disarm(profile, clock):
    gov, sim = make(fast(profile), clock)
    gov.arm("t")
    step(gov, clock, FULL)
    gov.pause()
    assert gov.state is GovernorState.paused and sim.received[-1].what == "stop"
    assert max(currents(step(gov, clock, FULL).governed)) == 0
    gov.resume()
    assert gov.state is GovernorState.armed and max(currents(step(gov, clock, FULL).governed)) > 0
    gov.disarm("therapist: rest")
    assert gov.state is GovernorState.disarmed and gov.faults == () and sim.received[-1].what == "stop"
    assert [e.kind for e in gov.events if e.kind in ("arm", "pause", "resume", "disarm")] == \
        ["arm", "pause", "resume", "disarm"]


def test_pulse_width_modulation(profile_pw, clock):
    p = dataclasses.replace(profile_pw, ramp_s=0.0, slew_us_per_s=1e7)
    gov, sim = make(p, clock)
    gov.arm("t")
    cmd = step(gov, clock, {"AD": 1.0, "PM": 0.51, "LOTB": 0.0})
    ad, pm, lotb = (cmd.governed[p.channel_numbers.index(ch)] for ch in (1, 3, 5))
    assert (ad.current_ma, ad.pulse_width_us) == (40.0, 300.0)     # charge cap 12 uC / 40 mA = 300 us
    assert (pm.current_ma, pm.pulse_width_us) == (42.0, 200.0)     # 100 + 0.5 * 200
    assert lotb.current_ma == 0.0                                  # zero is 0 mA, whatever the width
    assert [c.reason for c in cmd.clamps if c.channel == 1] == ["charge"]


def test_context_manager_stops_on_exception(profile, clock):
    sim = SimStimulator(clock)
    with pytest.raises(ZeroDivisionError):
        with Governor(fast(profile), sim, clock=clock, threads=False, install_exit_handlers=False) as gov:
            gov.arm("t")
            gov.command(FULL, clock.advance(0.01))
            gov._service_writer()
            1 / 0
    assert gov.state is GovernorState.closed
    assert [r.what for r in sim.received][-2:] == ["stop", "close"]
    assert any(e.kind == "fault" and "ZeroDivisionError" in e.detail for e in gov.events)


def test_events_observer_and_clamp_episodes(profile, clock):
    seen = []
    sim = SimStimulator(clock)
    gov = Governor(dataclasses.replace(profile, ramp_s=0.0), sim, clock=clock, threads=False,
                   install_exit_handlers=False, on_event=seen.append)
    gov.open()
    gov.arm("t")
    for _ in range(3):
        step(gov, clock, {"AD": 1.0})
    step(gov, clock, {"AD": 0.0})
    kinds = [(e.kind, e.detail) for e in seen]
    assert ("clamp_start", "channel 1: slew") in kinds and ("clamp_end", "channel 1: slew") in kinds


# -- with the real threads ----------------------------------------------------------------------------------------
def test_blocked_device_write_does_not_stall_command_or_watchdog(profile):
    """pysciencemode blocks until RehaStim2 acks: the loop must not wait, and the watchdog must zero."""
    sim = SimStimulator()
    release = threading.Event()
    gov = Governor(fast(profile), sim, install_exit_handlers=False, write_timeout_s=0.15)
    try:
        gov.open()
        gov.arm("t")
        sim.block_writes(release)
        gov.command(FULL, time.monotonic())
        deadline = time.monotonic() + 2
        while sim.writes_in_progress == 0 and time.monotonic() < deadline:
            time.sleep(0.001)
        assert sim.writes_in_progress == 1          # the writer is stuck inside _write
        t0 = time.perf_counter()
        for _ in range(20):
            gov.command(FULL, time.monotonic())
        assert time.perf_counter() - t0 < 0.1       # 20 commands, none waited for the device
        deadline = time.monotonic() + 2
        while gov.state is not GovernorState.fault and time.monotonic() < deadline:
            gov.command(FULL, time.monotonic())      # the loop keeps going: the watchdog stays quiet
            time.sleep(0.01)
        assert gov.faults[0].kind is FaultKind.stimulator_silent
        assert sim.writes_in_progress == 1          # still blocked, and yet:
        assert sim.received[-1].what == "stop" and max(currents(sim.received[-1].setpoints)) == 0
    finally:
        release.set()
        gov.close()


def test_watchdog_thread_fires_when_the_loop_stops(profile):
    sim = SimStimulator()
    with Governor(fast(profile), sim, install_exit_handlers=False) as gov:
        gov.arm("t")
        for _ in range(10):
            gov.command(FULL, time.monotonic())
            time.sleep(0.01)
        t_last = time.monotonic()
        deadline = t_last + 2
        while gov.state is not GovernorState.fault and time.monotonic() < deadline:
            time.sleep(0.002)
        assert gov.faults[0].kind is FaultKind.watchdog
        stop = [r for r in sim.received if r.what == "stop"][-1]
        # within one watchdog period, plus the scheduling slack of a loaded 2-core machine
        assert stop.t_s - t_last <= gov.watchdog_s + 0.1
        assert max(currents(stop.setpoints)) == 0.0


def test_a_device_that_holds_its_setpoints_is_not_sent_the_same_ones_again_within_its_hold(profile, clock):
    """`Stimulator.hold_s` (RehaStim2: 0.2 s): an unchanged command is written again only once the hold has
    passed since the last write; a changed one at once; after a re-arm (a new arming) at once. What the
    simulated device received is the reference."""
    sim = SimStimulator(clock)
    sim.hold_s = 0.2
    gov = Governor(fast(profile), sim, clock=clock, threads=False, install_exit_handlers=False)
    gov.open()
    gov.arm("test")
    writes = lambda: [r for r in sim.received if r.what == "write"]
    step(gov, clock, {"AD": 0.5})
    assert len(writes()) == 1
    for _ in range(10):                      # 0.11 s of the same command: held
        step(gov, clock, {"AD": 0.5})
    assert len(writes()) == 1 and gov.writes_held == 10
    for _ in range(9):                       # past 0.2 s since the write: written again, once
        step(gov, clock, {"AD": 0.5})
    assert len(writes()) == 2
    step(gov, clock, {"AD": 0.6})            # changed: at once
    assert len(writes()) == 3 and writes()[-1].max_current_ma > writes()[-2].max_current_ma
    gov.pause()
    gov.resume()
    step(gov, clock, {"AD": 0.6})            # a new arming: written although unchanged
    assert len(writes()) == 4
    # without a hold (the default, e.g. CANopen's deadline-monitored setpoints) every command is written
    sim2 = SimStimulator(clock)
    gov2 = Governor(fast(profile), sim2, clock=clock, threads=False, install_exit_handlers=False)
    gov2.open()
    gov2.arm("test")
    for _ in range(5):
        step(gov2, clock, {"AD": 0.5})
    assert len([r for r in sim2.received if r.what == "write"]) == 5 and gov2.writes_held == 0


def test_the_arm_and_resume_events_carry_the_ramp_start(profile):
    """One clock read for the arm event's time and the ramp's start (replay re-runs the ramp from the event):
    a clock that advances at every read would put them apart otherwise."""
    t = [100.0]

    def clock():
        t[0] += 0.001
        return t[0]
    sim = SimStimulator(clock)
    gov = Governor(profile, sim, clock=clock, threads=False, install_exit_handlers=False)
    gov.open()
    gov.arm("test")
    ev = [e for e in gov.events if e.kind == "arm"][-1]
    assert ev.t_s == gov._ramp_t0
    gov.pause()
    gov.resume()
    ev = [e for e in gov.events if e.kind == "resume"][-1]
    assert ev.t_s == gov._ramp_t0


# -- a simulated participant's profile on a device that may be real (review 35525ed finding 6) ---------------

class _MaybeReal(SimStimulator):
    """The in-process stimulator standing in for a driver whose device may be a real one."""

    def _simulated_reason(self) -> str:
        return ""


def test_simulated_profile_refused_on_a_device_that_may_be_real(profile, clock):
    assert profile.simulated                                  # profiles/sim_participant.toml says so
    dev = _MaybeReal(clock)
    gov = Governor(profile, dev, clock=clock, threads=False, install_exit_handlers=False)
    with pytest.raises(ConfigError, match=r"simulated participant's \(SIM-001.*--allow-simulated-profile"):
        gov.open()
    assert dev.received == [] and gov.state is GovernorState.closed      # nothing reached the device
    events = []
    gov = Governor(profile, _MaybeReal(clock), clock=clock, threads=False, install_exit_handlers=False,
                   simulated_profile_override="bench test, load resistors, nobody connected",
                   on_event=events.append)
    gov.open()
    assert gov.state is GovernorState.disarmed
    opened = [e for e in events if e.kind == "open"]
    assert opened and "MAY BE REAL" in opened[0].detail and "load resistors" in opened[0].detail


def test_simulated_devices_are_told_apart_from_devices_that_may_be_real(clock):
    import os
    from alfs.stim.governor import simulated_device_reason
    from alfs.stim.rehastim2 import RehaStim2
    from alfs.stim.stimulator import from_spec
    assert "in-process" in simulated_device_reason(SimStimulator(clock))
    assert simulated_device_reason(RehaStim2("/dev/null")) == ""           # a character device, not a pty
    assert simulated_device_reason(RehaStim2("/dev/ttyUSB-alfs-none")) == ""  # missing: may be real
    master, slave = os.openpty()
    try:
        assert "pseudo-terminal" in simulated_device_reason(RehaStim2(os.ttyname(slave)))
    finally:
        os.close(master)
        os.close(slave)
    assert "virtual bus" in simulated_device_reason(from_spec("canopen:virtual:node=5"))


def test_the_signal_fault_message_fits_every_program():
    """Review 35525ed finding 23: Ctrl-C in `alfs stim-check` said "Start a new session" (there is none)."""
    text = FaultKind.signal.message("SIGINT received (Ctrl-C)")
    assert "session" not in text.lower() and "What to do" in text and "start the program again" in text
