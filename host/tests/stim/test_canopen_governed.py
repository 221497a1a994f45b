"""The governor driving the CANopen stimulator end to end: what the node receives is what the
governor governed, a node fault latches the governor, its watchdog and a killed host both end in
zero at the node (the node's own log and clock are the reference)."""
import math
import os
import signal
import subprocess
import sys
import textwrap
import time
import uuid

import pytest

from alfs.sim.canopen_node import NodeProcess, SimulatedCanopenNode
from alfs.stim import canopen_profile as P
from alfs.stim.canopen_driver import CanopenStimulator, parse_spec
from alfs.stim.faults import FaultKind
from alfs.stim.governor import Governor, GovernorState
from alfs.stim.profile import load_profile
from stim_testkit import PROFILE_CURRENT
from stim_testkit import wait_for as _wait_for

MUSCLES = ("AD", "PD", "PM", "LBB", "LOTB", "LATB")
TICK_S = 0.0125                               # ~80 Hz: one command per force sample


def wait_for(cond, timeout_s=5.0, what="condition"):
    return _wait_for(cond, timeout_s, what, poll_s=0.005)


def activations(k):
    t = k * TICK_S
    return {m: 0.5 + 0.5 * math.sin(2 * math.pi * (0.7 * t + i / 6)) for i, m in enumerate(MUSCLES)}


def run_loop(gov, acts, duration_s):
    cmds, k, t0 = [], 0, time.monotonic()
    while time.monotonic() - t0 < duration_s:
        cmds.append(gov.command(acts(k) if callable(acts) else acts, time.monotonic()))
        k += 1
        time.sleep(TICK_S)
    return cmds


def fast(profile):
    """The profile with a short ramp, so that fault tests stimulate at once."""
    from dataclasses import replace
    return replace(profile, ramp_s=0.05)


@pytest.fixture
def profile():
    return load_profile(PROFILE_CURRENT)


def node_vectors(events, n_pdos):
    """The 6-channel current vectors the node received, tick by tick (RPDO1..n with one alive counter)."""
    out, current, counter = [], None, None
    for e in events:
        if e["ev"] != "rx_setpoint":
            continue
        if e["pdo"] == 1:
            current, counter = {}, e["counter"]
        if current is None or e["counter"] != counter:
            continue
        for ch, current_ma, *_ in e["channels"]:
            current[ch] = current_ma
        if e["pdo"] == n_pdos and len(current) == 2 * n_pdos:
            out.append(tuple(current[c] for c in range(1, 2 * n_pdos + 1)))
            current = None
    return out


OVERLOAD = ("EMCY 0x8130", "EMCY 0x8100", "EMCY 0x8250", "no heartbeat", "left OPERATIONAL")


def overloaded(gov) -> bool:
    """The run was cut by the machine, not by the code under test: the governor's watchdog (the test's
    own loop starved) or a host starved of its heartbeat/SYNC/setpoints as the node saw it."""
    return bool(gov.faults) and all(f.kind is FaultKind.watchdog or any(o in f.message for o in OVERLOAD)
                                    for f in gov.faults)


def test_what_the_node_receives_is_what_the_governor_governed(tmp_path, profile):
    """4 s of governed stream; a run cut by an overloaded machine (see `overloaded`) is repeated, 3 at most."""
    for attempt in range(3):
        with NodeProcess(5, tmp_path / str(attempt)) as proc:
            drv = CanopenStimulator(parse_spec(f"slcan:{proc.port}:node=5:settle_s=0"))
            acks = []
            gov = Governor(profile, drv, install_exit_handlers=False, on_ack=acks.append)
            with gov:
                gov.arm("test: governed CANopen stream")
                cmds = run_loop(gov, activations, 4.0)
                state, faults = gov.state, gov.faults
                time.sleep(0.1)
            events = proc.events()
        if state is GovernorState.armed:
            break
        assert overloaded(gov), faults
    else:
        pytest.fail(f"the machine is too loaded: 3 governed runs cut short ({faults})", pytrace=False)
    governed = [tuple(s.current_ma for s in c.governed) for c in cmds if c.state is GovernorState.armed]
    sent = [tuple(s.current_ma for s in a.setpoints) for a in acks]
    received = node_vectors(events, 3)
    assert len(governed) >= 200 and len(sent) >= 0.9 * len(governed)
    it = iter(governed)                                  # each write is a governed tick, in order
    assert all(any(w == pytest.approx(g, abs=1e-9) for g in it) for w in sent)
    # the node received exactly those writes, in order; after them only the zeros of the final stop()
    assert received[:len(sent)] == [pytest.approx(w, abs=1e-9) for w in sent]
    assert all(r == (0.0,) * 6 for r in received[len(sent):])
    caps = [c.max_comfortable_ma for c in profile.channels]
    pulses = [e["pulsed_ma"][:6] for e in events if e["ev"] == "sync"]
    assert all(p <= cap + 1e-9 for pulse in pulses for p, cap in zip(pulse, caps)), "a pulse above a cap"
    assert max(max(p) for p in pulses) > 30.0, "it really stimulated"
    assert {s.pulse_width_us for a in acks for s in a.setpoints} == {300.0}


def test_node_emcy_latches_the_governor_and_rearming_re_enables(profile):
    channel = f"alfs-gov-{uuid.uuid4().hex[:6]}"
    with SimulatedCanopenNode(5, channel=channel) as node:
        gov = Governor(fast(profile), CanopenStimulator(parse_spec(f"virtual:node=5:channel={channel}")),
                       install_exit_handlers=False)
        with gov:
            gov.arm("test")
            run_loop(gov, {"AD": 0.8, "PM": 0.8}, 0.4)
            assert any(node.snapshot()["currents_ma"])
            node.inject_fault(P.FaultCode.OUTPUT_STAGE)
            wait_for(lambda: gov.state is GovernorState.fault, what="the governor's fault")
            fault = gov.faults[0]
            assert fault.kind is FaultKind.stimulator_error and "EMCY 0x2300" in fault.message
            assert "electrodes" in fault.message
            assert node.snapshot()["currents_ma"] == [0.0] * 8
            run_loop(gov, {"AD": 0.8, "PM": 0.8}, 0.2)        # commands while latched change nothing
            assert node.snapshot()["currents_ma"] == [0.0] * 8
            gov.arm("test: electrodes checked")
            run_loop(gov, {"AD": 0.8, "PM": 0.8}, 0.4)
            assert gov.state is GovernorState.armed, gov.faults
            assert node.snapshot()["state"] == "enabled" and any(node.snapshot()["currents_ma"])


def test_governor_watchdog_zeroes_the_node(profile):
    channel = f"alfs-gov-{uuid.uuid4().hex[:6]}"
    with SimulatedCanopenNode(5, channel=channel) as node:
        gov = Governor(fast(profile), CanopenStimulator(parse_spec(f"virtual:node=5:channel={channel}")),
                       install_exit_handlers=False, watchdog_s=0.1)
        with gov:
            gov.arm("test")
            run_loop(gov, {"AD": 0.8, "PM": 0.8}, 0.4)
            t_last = time.monotonic()                          # the control loop stops here
            wait_for(lambda: gov.state is GovernorState.fault, what="the watchdog")
            assert gov.faults[0].kind is FaultKind.watchdog
            def zeros_after_stop():
                return [e for e in node.log.of("output") if e["t"] > t_last and e["currents_ma"] == [0.0] * 8]
            try:
                zeros = wait_for(zeros_after_stop, what="zero at the node")
            except AssertionError:
                zeros = []
            assert zeros, (f"no zero at the node after the loop stopped at t={t_last:.4f}; faults "
                           f"{[(f.kind.name, f.t_s, f.detail) for f in gov.faults]}; the node's last outputs "
                           f"{node.log.of('output')[-4:]}")
            zero = zeros[0]
            # the watchdog stops the node (NMT stop) or the node's own setpoint deadline got there first
            assert zero["reason"] in ("NMT stop", "fault SETPOINT_TIMEOUT", "sync")
            assert zero["t"] - t_last < 0.1 + 0.05


HOST = textwrap.dedent("""
    import sys, time
    from alfs.stim.canopen_driver import CanopenStimulator, parse_spec
    from alfs.stim.governor import Governor
    from alfs.stim.profile import load_profile
    gov = Governor(load_profile(sys.argv[2]), CanopenStimulator(parse_spec(sys.argv[1])), install_exit_handlers=False)
    gov.open()
    gov.arm("host process")
    print("armed", flush=True)
    while True:
        gov.command({"AD": 0.8, "PD": 0.8}, time.monotonic())
        time.sleep(0.0125)
""")


def test_a_killed_host_leaves_the_node_at_zero_within_100_ms(tmp_path):
    """kill -9 of the host: nothing on the host runs any more; the node's heartbeat consumer acts."""
    profile = fast(load_profile(PROFILE_CURRENT))
    path = tmp_path / "fast.toml"
    from alfs.stim.profile import dumps_profile
    path.write_text(dumps_profile(profile))
    with NodeProcess(5, tmp_path) as proc:
        host = subprocess.Popen([sys.executable, "-c", HOST, f"slcan:{proc.port}:node=5:settle_s=0", str(path)],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            assert host.stdout.readline().strip() == "armed", host.stderr.read()
            wait_for(lambda: any(e["ev"] == "sync" and any(e["pulsed_ma"]) for e in proc.events()),
                     what="pulses from the host process")
            t_kill = time.monotonic()
            os.kill(host.pid, signal.SIGKILL)
            host.wait(5)
            zero = wait_for(lambda: [e for e in proc.events() if e["ev"] == "output" and e["t"] > t_kill
                                     and e["currents_ma"] == [0.0] * 8], what="zero at the node")[0]
        finally:
            if host.poll() is None:
                host.kill()
            host.stdout.close()
            host.stderr.close()
        events = proc.events()
    last_hb = max(e["t"] for e in events if e["ev"] == "host_hb")
    assert zero["reason"] in ("fault HOST_HEARTBEAT_LOST", "fault SYNC_LOST", "fault SETPOINT_TIMEOUT", "sync")
    # no SYNC after the kill means no pulse; the fault latches 100 ms after the last heartbeat (+ one tick)
    assert not [e for e in events if e["ev"] == "sync" and e["t"] > t_kill + 0.05 and any(e["pulsed_ma"])]
    fault = [e for e in events if e["ev"] == "fault" and e["t"] > t_kill][0]
    assert fault["name"] in ("HOST_HEARTBEAT_LOST", "SYNC_LOST", "SETPOINT_TIMEOUT")
    assert fault["t"] - t_kill <= P.HEARTBEAT_CONSUMER_MS / 1000 + P.HOST_HEARTBEAT_PERIOD_S
    assert fault["t"] - last_hb <= P.HEARTBEAT_CONSUMER_MS / 1000 + P.HOST_HEARTBEAT_PERIOD_S
