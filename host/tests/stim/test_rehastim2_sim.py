"""Real pysciencemode 1.1.5 (through the RehaStim2 driver and the governor) against the simulated
RehaStim2 in its own process on a pty. What the device received is read from its own log, written by
an independent implementation of the protocol (alfs.sim.rehastim2_codec / _device).

Timing bounds use the device's clock (CLOCK_MONOTONIC, shared with this process) and leave room for a
loaded 2-core machine; the logic they check is exact (values, order, which packets).
"""
import dataclasses
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from alfs.errors import StimulatorPortError, StimulatorSilentError
from alfs.sim.rehastim2 import SimulatedRehaStim2
from alfs.stim.faults import FaultKind
from alfs.stim.governor import Governor, GovernorState
from alfs.stim.rehastim2 import RehaStim2
from alfs.stim.stimulator import from_spec

HERE = Path(__file__).resolve().parent
DEVICE_WATCHDOG_S = 1.2
SLACK_S = 0.4          # scheduling slack of a loaded machine, on top of the specified times
ACK_S = 1.0
"""Reply timeout in these tests: the simulated device is a process on a shared, loaded machine and can be
descheduled for a few hundred ms (seen: 370 ms at a load of 10 on 2 cores), which a real RehaStim2 is not.
The product's default (60 ms) is checked by test_default_reply_timeout and test_rehastim2_silence.py."""


def driver(device, **kw):
    return RehaStim2(device.port, ack_timeout_s=kw.pop("ack_timeout_s", ACK_S), **kw)


@pytest.fixture
def device():
    with SimulatedRehaStim2() as dev:
        yield dev


def fast(profile):
    return dataclasses.replace(profile, ramp_s=0.0, slew_ma_per_s=1e6)


def starts(dev):
    return [e for e in dev.events("rx") if e["cmd"] == "StartChannelListMode"]


def last_output(dev):
    outs = dev.events("output")
    return outs[-1] if outs else None


def stopped_after(dev, t, wait_s=3.0):
    """The first output event at or after `t` that is not stimulating (the device's own record; waits for
    the device process to write it)."""
    def find(events):
        for e in events:
            if e["ev"] == "output" and e["t_s"] >= t - 1e-6 and not e["stimulating"]:
                return e
        return None
    try:
        return dev.wait_for(find, timeout_s=wait_s)
    except TimeoutError:
        return None


def run_loop(gov, acts, duration_s, period_s=0.025):
    cmds = []
    t0 = time.monotonic()
    k = 0
    while time.monotonic() - t0 < duration_s:
        cmds.append(gov.command(acts(k) if callable(acts) else acts, time.monotonic()))
        k += 1
        time.sleep(max(0.0, t0 + k * period_s - time.monotonic()))
    return cmds


# -- connection ------------------------------------------------------------------------------------------------
def test_constructor_guard_names_the_port_when_nothing_answers():
    master, slave = os.openpty()
    try:
        port = os.ttyname(slave)
        drv = RehaStim2(port)
        t0 = time.monotonic()
        with pytest.raises(StimulatorSilentError) as ei:
            drv.open(40.0, [1], timeout_s=0.3)
        assert time.monotonic() - t0 < 2.0
        msg = str(ei.value)
        assert port in msg and "no Init packet from the device within 0.3 s" in msg
        drv.close()
    finally:
        os.close(master)
        os.close(slave)


def test_missing_port_is_a_clear_error():
    with pytest.raises(StimulatorPortError, match=r"RehaStim2: cannot open /dev/alfs-no-such-port"):
        RehaStim2("/dev/alfs-no-such-port").open(40.0, [1], timeout_s=0.3)


def test_spec_string(device):
    drv = from_spec(f"rehastim2:{device.port}")
    assert isinstance(drv, RehaStim2) and drv.port_name == device.port
    drv = from_spec(f"rehastim2:{device.port}:ack_ms=500")
    assert drv.ack_timeout_s == 0.5 and drv.port_name == device.port
    with pytest.raises(Exception, match="unknown option 'baud'"):
        from_spec(f"rehastim2:{device.port}:baud=9600")


def test_default_reply_timeout():
    """The device's average answer time (< 20 ms, ScienceMode2 description Table 7) + a USB-serial adapter's
    latency timer (16 ms) + the line (longest update and its ack, stuffed: <= 93 bytes of 11 bits at 460800
    baud), with at least 20 ms to spare for scheduling, and short enough that a silent device is zeroed
    within the 100 ms budget (timeout + the stop's write, a few ms); the governor's silent limit above it."""
    drv = RehaStim2("/dev/null")
    assert drv.ack_timeout_s == 0.06
    line_s = 93 * 11 / 460800
    assert 0.020 + 0.016 + line_s + 0.020 <= drv.ack_timeout_s <= 0.100 - 0.030
    from alfs.stim.governor import Governor
    from alfs.stim.profile import load_profile
    from stim_testkit import PROFILE_CURRENT
    gov = Governor(load_profile(PROFILE_CURRENT), drv, install_exit_handlers=False, threads=False)
    assert gov.write_timeout_s == pytest.approx(max(0.25, drv.max_write_s + 0.05))


def test_init_until_acknowledged_then_channel_list(device):
    time.sleep(1.1)                      # nobody connected: Init every 500 ms
    inits = [e for e in device.events("tx") if e["cmd"] == "Init"]
    assert len(inits) >= 2
    gaps = [b["t_s"] - a["t_s"] for a, b in zip(inits, inits[1:])]
    assert all(0.45 <= g <= 0.5 + SLACK_S for g in gaps), gaps
    drv = driver(device)
    drv.open(40.0, [1, 3, 5], timeout_s=3.0)
    try:
        assert device.events("connected")
        lists = device.events("channel_list")
        assert lists[-1]["active"] == [1, 3, 5] and lists[-1]["main_interval_ms"] == 25.0
        n_inits = len([e for e in device.events("tx") if e["cmd"] == "Init"])
        time.sleep(0.7)
        assert len([e for e in device.events("tx") if e["cmd"] == "Init"]) == n_inits   # acknowledged: no more
        # GetStimulationMode (sent by pysciencemode as 0x5F, its header quirk) is understood
        from pysciencemode.acks import get_mode_ack
        def ask():
            drv._client._send_packet("GetStimulationMode")
            return drv._client._get_last_ack()
        ack = drv._call("GetStimulationMode", ask)      # under the driver's lock: its idle poll keeps off
        assert get_mode_ack(ack) == "Stimulation initialized"
        assert [e for e in device.events("rx") if e["cmd"] == "GetStimulationMode"][-1]["header_quirk"] is True
    finally:
        drv.close()


def test_idle_connection_is_kept_alive(device):
    """pysciencemode alone leaves gaps of up to 1.6 s (> the device's 1.2 s); the driver's keep-alive not."""
    drv = driver(device)
    drv.open(40.0, [1], timeout_s=3.0)
    try:
        t0 = time.monotonic()
        time.sleep(3.0)
        assert not device.events("watchdog_lapse")
        rx = [e["t_s"] for e in device.events("rx") if e["t_s"] >= t0]
        assert max(b - a for a, b in zip([t0] + rx, rx)) < DEVICE_WATCHDOG_S - 0.3
    finally:
        drv.close()


# -- the governed stream -----------------------------------------------------------------------------------------
def test_updates_at_40_hz_for_10_s_equal_the_governed_currents(device, profile):
    """10 s at 40 Hz. On a loaded shared machine this test's own loop can stall for longer than the
    watchdog (seen: 392 ms); the governor then rightly faults. Such a stall is counted, the loop re-arms
    and goes on: the check (every update the device received is a governed one, exactly, in order)
    holds across re-arms."""
    import math
    acks = []
    gov = Governor(profile, driver(device), watchdog_s=0.25, install_exit_handlers=False, on_ack=acks.append)
    governed, stalls = [], 0
    with gov:
        gov.arm("test: 40 Hz stream")
        t0 = time.monotonic()
        k = 0
        while time.monotonic() - t0 < 10.0:
            t = k * 0.025
            acts = {m: 0.5 + 0.5 * math.sin(2 * math.pi * (0.7 * t + i / 6)) for i, m in
                    enumerate(("AD", "PD", "PM", "LBB", "LOTB", "LATB"))}
            cmd = gov.command(acts, time.monotonic())
            if cmd.state is GovernorState.armed:
                governed.append(tuple(int(s.current_ma) for s in cmd.governed))
            elif gov.state is GovernorState.fault:
                assert [f.kind for f in gov.faults] == [FaultKind.watchdog], gov.faults   # only our own stalls
                stalls += 1
                gov.arm("test: re-arm after a stall of this test's loop")
            k += 1
            time.sleep(max(0.0, t0 + k * 0.025 - time.monotonic()))
        t_end = time.monotonic()
        time.sleep(0.05)              # the last ack (the governor's watchdog then stops the device)
    # the stop's own zero updates (20 us) are not governed updates
    updates = [e for e in starts(device) if e["t_s"] < t_end and e["channels"][0]["pulse_width_us"] != 20]
    received = [tuple(ch["current_ma"] for ch in e["channels"]) for e in updates]
    widths = {ch["pulse_width_us"] for e in updates for ch in e["channels"]}
    assert stalls <= 5, f"{stalls} stalls of the test loop: machine too loaded for this test"
    assert len(governed) >= 350                                  # ~400 ticks in 10 s
    assert widths == {300}
    it = iter(governed)
    assert all(any(r == g for g in it) for r in received)        # nothing invented, altered or reordered
    assert received[-1] == governed[-1]
    assert len(received) >= 0.95 * len(governed)                 # at most a few coalesced by the writer
    acked = [tuple(int(s.current_ma) for s in a.setpoints) for a in acks]
    assert acked[:len(received)] == received
    assert max(max(r) for r in received) <= 48                   # the largest cap of the profile
    assert any(max(r) > 30 for r in received)                    # and it really stimulated


def test_device_refuses_what_is_out_of_range(device):
    """The device's own checks (the governor never sends this): 131 mA, 501 us, wrong mode."""
    from pysciencemode.utils import packet_construction
    drv = driver(device)
    drv.open(40.0, [2], timeout_s=3.0)
    try:
        client = drv._client
        for data in ([0, 0, 200, 131], [0, 1, 245, 10], [3, 0, 200, 10], [0, 0, 200]):
            client.port.write(packet_construction(client.packet_count, "StartChannelListMode", data))
            client.packet_count += 1
            time.sleep(0.05)
        refused = [e for e in device.events("refused")]
        assert [r["result"] for r in refused[-4:]] == [-2, -2, -2, -2]
        assert "131 mA > 130 mA" in refused[-4]["why"] and "501 us > 500 us" in refused[-3]["why"]
        assert not any(e["stimulating"] for e in device.events("output"))
    finally:
        drv.close()


# -- faults: each ends in zero and a clear message ---------------------------------------------------------------
def armed_governor(device, profile, **kw):
    gov = Governor(fast(profile), driver(device), install_exit_handlers=False, **kw)
    gov.open()
    gov.arm("fault test")
    run_loop(gov, {"AD": 0.8, "PM": 0.8}, 0.3)
    assert last_output(device)["stimulating"]
    return gov


def keep_commanding_until_fault(gov, timeout_s=3.0):
    t0 = time.monotonic()
    while gov.state is not GovernorState.fault and time.monotonic() - t0 < timeout_s:
        gov.command({"AD": 0.8, "PM": 0.8}, time.monotonic())
        time.sleep(0.025)
    assert gov.state is GovernorState.fault, "no fault"
    return gov.faults[0]


def check_message(fault, *words):
    msg = fault.message
    assert "What to do:" in msg, msg
    for w in words:
        assert w in msg, (w, msg)


@pytest.mark.parametrize("code, words", [(-2, ["parameter error"]), (-3, ["wrong mode error"]),
                                         (-8, ["busy error"])])
def test_error_reply_is_a_nack_fault_and_zero(device, profile, code, words):
    gov = armed_governor(device, profile)
    try:
        device.command(f"error {code} 1")
        f = keep_commanding_until_fault(gov)
        assert f.kind is FaultKind.stimulator_nack
        check_message(f, device.port, *words)
        z = stopped_after(device, f.t_s)
        assert z is not None and z["t_s"] - f.t_s < SLACK_S
    finally:
        gov.close()
    assert not last_output(device)["stimulating"]


@pytest.mark.parametrize("code, words", [(-2, "electrode error"), (-1, "emergency switch")])
def test_stimulation_error_is_a_fault(device, profile, code, words):
    gov = armed_governor(device, profile)
    try:
        device.command(f"stim-error {code}")
        f = keep_commanding_until_fault(gov)
        assert f.kind is FaultKind.stimulator_error
        check_message(f, words, "electrodes")
        assert not last_output(device)["stimulating"]
    finally:
        gov.close()


def test_stimulation_error_while_disarmed_is_reported(device, profile):
    gov = Governor(fast(profile), driver(device), install_exit_handlers=False)
    with gov:
        device.command("stim-error -2")
        t0 = time.monotonic()
        while gov.state is not GovernorState.fault and time.monotonic() - t0 < 2:
            time.sleep(0.02)       # nothing is written: the driver's idle poll must see it
        assert gov.state is GovernorState.fault and gov.faults[0].kind is FaultKind.stimulator_error


def test_silent_device_is_a_fault_and_zero(device, profile):
    gov = armed_governor(device, profile)
    try:
        device.command("silent on")
        f = keep_commanding_until_fault(gov)
        assert f.kind is FaultKind.stimulator_silent
        check_message(f, device.port, "no reply")
        z = stopped_after(device, f.t_s)      # the device still hears the stop (only its TX is broken)
        assert z is not None and z["t_s"] - f.t_s < SLACK_S
    finally:
        gov.close()


def test_short_reply_delay_is_tolerated_long_one_is_a_fault(device, profile):
    gov = armed_governor(device, profile)
    try:
        device.command("delay 30")             # within MaxResponseTime (100 ms): just slower acks
        run_loop(gov, {"AD": 0.8, "PM": 0.8}, 0.5)
        assert gov.state is GovernorState.armed, gov.faults
        device.command(f"delay {ACK_S * 1000 + 500:.0f}")
        f = keep_commanding_until_fault(gov)
        assert f.kind is FaultKind.stimulator_silent
        check_message(f, device.port)
        z = stopped_after(device, f.t_s)
        assert z is not None and z["t_s"] - f.t_s < SLACK_S
    finally:
        gov.close()


def test_corrupt_reply_is_a_fault_and_zero(device, profile):
    gov = armed_governor(device, profile)
    try:
        device.command("corrupt tx 1")
        f = keep_commanding_until_fault(gov)
        assert f.kind is FaultKind.stimulator_corrupt
        check_message(f, device.port, "garbled", "cable")
        z = stopped_after(device, f.t_s)
        assert z is not None and z["t_s"] - f.t_s < SLACK_S
    finally:
        gov.close()


def test_corrupted_commands_end_in_zero_by_the_device_watchdog(device, profile):
    """Everything the host sends arrives garbled: the host cannot even send the stop. The device answers
    "transfer error" and, with no valid packet for 1.2 s, stops by itself."""
    gov = armed_governor(device, profile)
    try:
        device.command("corrupt rx -1")
        f = keep_commanding_until_fault(gov)
        assert f.kind is FaultKind.stimulator_nack
        check_message(f, "transfer error")
        lapse = device.wait_for(lambda ev: [e for e in ev if e["ev"] == "watchdog_lapse"],
                                timeout_s=DEVICE_WATCHDOG_S + 2)[0]
        last_valid = max(e["t_s"] for e in device.events("rx"))
        assert DEVICE_WATCHDOG_S <= lapse["t_s"] - last_valid <= DEVICE_WATCHDOG_S + SLACK_S
        assert not last_output(device)["stimulating"]
    finally:
        device.command("clear")
        gov.close()


def test_vanished_device_is_port_gone_and_stops_on_its_own_watchdog(device, profile):
    gov = armed_governor(device, profile)
    try:
        device.command("vanish")
        f = keep_commanding_until_fault(gov)
        assert f.kind is FaultKind.port_gone
        check_message(f, device.port, "Reconnect")
        lapse = device.wait_for(lambda ev: [e for e in ev if e["ev"] == "watchdog_lapse"],
                                timeout_s=DEVICE_WATCHDOG_S + 2)[0]
        vanish = device.events("vanish")[0]
        assert lapse["t_s"] - vanish["t_s"] <= DEVICE_WATCHDOG_S + SLACK_S
        assert not last_output(device)["stimulating"]
    finally:
        gov.close()


def test_rearm_after_a_fault_reinitialises_the_device(device, profile):
    gov = armed_governor(device, profile)
    try:
        device.command("error -2 1")
        keep_commanding_until_fault(gov)
        gov.arm("operator: checked")
        run_loop(gov, {"AD": 0.8}, 0.3)
        assert gov.state is GovernorState.armed and last_output(device)["stimulating"]
        assert len(device.events("channel_list")) == 2
    finally:
        gov.close()


def test_governor_watchdog_zeroes_the_device(device, profile):
    gov = armed_governor(device, profile)
    try:
        t_last = time.monotonic()          # the loop stops commanding here
        deadline = t_last + 2
        while gov.state is not GovernorState.fault and time.monotonic() < deadline:
            time.sleep(0.005)
        assert gov.faults[0].kind is FaultKind.watchdog
        z = stopped_after(device, t_last)
        assert z is not None and z["t_s"] - t_last <= gov.watchdog_s + 0.15
    finally:
        gov.close()


# -- process exit by any path --------------------------------------------------------------------------------------
def start_host(device, mode):
    proc = subprocess.Popen([sys.executable, str(HERE / "stim_host_process.py"), device.port, mode, str(ACK_S)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    line = proc.stdout.readline()
    assert line.strip() == "STIMULATING", (line, proc.stderr.read() if proc.poll() is not None else "")
    assert last_output(device)["stimulating"]
    return proc


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_signal_stops_the_stimulator_before_exit(device, sig):
    proc = start_host(device, "wait")
    t_sig = time.monotonic()
    proc.send_signal(sig)
    rc = proc.wait(10)
    z = stopped_after(device, t_sig)
    assert z is not None and z["t_s"] - t_sig < SLACK_S and z["why"] in ("update", "StopChannelListMode")
    assert rc != 0
    assert not device.events("watchdog_lapse")       # stopped by the host, not by the device's watchdog


def test_returning_without_close_stops_the_stimulator_and_exits(device):
    proc = start_host(device, "return")
    rc = proc.wait(10)                      # pysciencemode's non-daemon threads must not hang the exit
    assert rc == 0
    assert not last_output(device)["stimulating"]
    assert not device.events("watchdog_lapse")
    assert any(e["cmd"] == "StopChannelListMode" for e in device.events("rx"))


def test_uncaught_exception_in_the_loop_thread_stops_at_once(device):
    proc = start_host(device, "thread-exception")
    out, err = proc.communicate(timeout=10)
    assert "STATE fault exception" in out, (out, err)
    assert "simulated bug in the control loop" in err
    assert not last_output(device)["stimulating"]


def test_stalled_loop_in_a_live_process_is_stopped_by_the_governor_watchdog(device):
    proc = start_host(device, "stall")
    try:
        line = proc.stdout.readline()
        assert line.strip() == "STATE fault watchdog"
        assert not last_output(device)["stimulating"]
    finally:
        proc.kill()
        proc.wait(5)


def test_kill_9_is_covered_by_the_device_watchdog(device):
    proc = start_host(device, "wait")
    proc.send_signal(signal.SIGKILL)
    proc.wait(5)
    t_kill = time.monotonic()
    lapse = device.wait_for(lambda ev: [e for e in ev if e["ev"] == "watchdog_lapse"],
                            timeout_s=DEVICE_WATCHDOG_S + 3)[0]
    last_rx = max(e["t_s"] for e in device.events("rx"))
    assert DEVICE_WATCHDOG_S <= lapse["t_s"] - last_rx <= DEVICE_WATCHDOG_S + SLACK_S
    assert lapse["stimulating_before"] is True
    assert lapse["t_s"] - t_kill <= DEVICE_WATCHDOG_S + SLACK_S
    assert not last_output(device)["stimulating"]
    time.sleep(0.6)
    assert [e for e in device.events("tx") if e["cmd"] == "Init" and e["t_s"] > lapse["t_s"] - 1e-6]


def test_sticky_stop_refuses_until_reenabled(device):
    from alfs.errors import StimulatorStoppedError
    from alfs.stim.stimulator import Setpoint
    drv = driver(device)
    drv.open(40.0, [1, 2], timeout_s=3.0)
    try:
        drv._write([Setpoint(1, 12.0, 300.0), Setpoint(2, 0.0, 300.0)])
        device.wait_for(lambda ev: [e for e in ev if e["ev"] == "rx" and e["cmd"] == "StartChannelListMode"
                                    and e["channels"][0]["current_ma"] == 12])
        n = len(starts(device))
        drv.stop()
        # The stop's own zero update reaches the device (wait for it: the device logs asynchronously).
        assert device.wait_for(lambda ev: len([e for e in ev if e["ev"] == "rx"
                                               and e["cmd"] == "StartChannelListMode"]) >= n + 1)
        with pytest.raises(StimulatorStoppedError, match=device.port):
            drv._write([Setpoint(1, 12.0, 300.0), Setpoint(2, 0.0, 300.0)])
        time.sleep(0.1)
        assert len(starts(device)) == n + 1          # only the stop's own zero update reached the device
        assert starts(device)[-1]["channels"][0]["current_ma"] == 0
        assert not last_output(device)["stimulating"]
        drv._reenable(40.0, [1, 2])
        drv._write([Setpoint(1, 12.0, 300.0), Setpoint(2, 0.0, 300.0)])
        assert device.wait_for(lambda ev: [e for e in ev if e["ev"] == "output" and e["stimulating"]
                                           and e["channels"]["1"][0] == 12])
    finally:
        drv.close()
