"""Every fault path of a live session ends in zero stimulation, a message a person can act on and a recorded
event, and re-arming is an explicit operator action. Faults are injected through the session's injection
points (alfs.session.faults), the way the fault campaign (issue 12) will, on the simulated chain; the
simulated stimulator's own log is the reference for what the device was told and when.
"""
import io

import numpy as np
import pytest

from alfs.recording.reader import open_recording
from alfs.session.faults import FaultInjector, Injection
from alfs.session.view import KeyReader

# (session time of the injection, point, value, duration, expected fault code)
PLAN = [(5.0, "tick", float("nan"), 0.0, "controller_error"),
        (7.0, "force", float("nan"), 0.0, "force_invalid"),
        (9.0, "loop_stall", 0.45, 0.0, "watchdog"),
        (11.0, "recorder", float("nan"), 0.0, "recorder_error"),
        (13.0, "emg", 0.0, 1.0, "emg_flat")]           # a flat EMG chunk stream for 1 s (policy "fault")


@pytest.fixture(scope="module")
def faulted(tmp_path_factory, product_elf):
    from alfs.session.demo import run_demo
    inj = FaultInjector([Injection(p, at_s=t, duration_s=d, value=v, message=f"test: {p}")
                         for t, p, v, d, _ in PLAN])
    rearm = {"t": None}

    def during(session, elapsed_s):            # the operator re-arms 0.6 s after each fault
        if session.state == "fault":
            if rearm["t"] is None:
                rearm["t"] = elapsed_s
            elif elapsed_s - rearm["t"] > 0.6:
                session.arm("test: operator re-arms after reading the fault")
                rearm["t"] = None

    keys = KeyReader(io.StringIO("wait 17.5\nq\n")).__enter__()     # the operator ends it with q
    res = run_demo(30.0, tmp_path_factory.mktemp("faults"), plain=True, report=False, stream=io.StringIO(),
                   progress=False, injector=inj, during=during, keys=keys, stimulator="sim",
                   changes={("stimulation", "watchdog_ms"): 250.0, ("force", "stale_ms"): 300.0,
                            ("emg", "stale_ms"): 500.0})
    with open_recording(res.paths["recording"]) as r:
        events = r.table("events/log").rows()
    t0 = next(e["t_host_s"] for e in events if e["code"] == "session_start")
    return res, events, t0


def _zero_after(stim, t_fault, until):
    """(first stop entry after t_fault, any non-zero write between t_fault and `until`)."""
    stop = next((x.t_s for x in stim.received if x.what == "stop" and x.t_s >= t_fault - 1e-3), None)
    late = [x for x in stim.received if x.what == "write" and t_fault + 0.01 < x.t_s < until and x.max_current_ma > 0]
    return stop, late


@pytest.mark.parametrize("t_inj, point, value, dur, code", PLAN, ids=[p[1] for p in PLAN])
def test_fault_ends_in_zero_a_message_and_an_event(faulted, t_inj, point, value, dur, code):
    res, events, t0 = faulted
    # the first fault of that kind after the injection (a loaded machine may add timing faults of its own)
    faults = [e for e in events if e["kind"] == "fault" and e["code"] == code
              and e["t_host_s"] - t0 >= t_inj - 0.05]
    assert faults, f"no {code} fault recorded; faults: {[(e['code'], e['t_host_s'] - t0) for e in events if e['kind'] == 'fault']}"
    f = faults[0]
    assert f["t_host_s"] - t0 <= t_inj + 1.5
    assert "What to do:" in f["message"] and len(f["message"]) > 60
    arms = sorted(e["t_host_s"] for e in events if e["code"] == "arm" and e["t_host_s"] > f["t_host_s"])
    until = arms[0] if arms else np.inf
    stop, late = _zero_after(res.stimulator, f["t_host_s"], until)
    assert stop is not None and stop - f["t_host_s"] < 0.05, "the stimulator was not stopped at once"
    assert not late, f"non-zero writes after the {code} fault and before the re-arm: {late[:3]}"
    # re-arming was the operator's, with a reason
    if arms:
        arm_ev = next(e for e in events if e["code"] == "arm" and e["t_host_s"] == arms[0])
        assert "re-arms" in arm_ev["message"] and code in arm_ev["message"]   # the cleared fault is named


def test_injections_are_recorded(faulted):
    res, events, t0 = faulted
    plan = [e for e in events if e["code"] == "injected"]
    assert any("loop stall" in e["message"] for e in plan)


def test_operator_stop_zeroes_first_then_closes_the_recording(faulted):
    res, events, t0 = faulted
    stop_ev = next(e for e in events if e["code"] == "stop")
    assert "operator pressed q" in stop_ev["message"]
    end = next(e for e in events if e["code"] == "recording_end")
    last_dev = [x for x in res.stimulator.received if x.t_s <= end["t_host_s"]][-1]
    assert last_dev.what in ("stop", "close") and last_dev.max_current_ma == 0.0
    assert last_dev.t_s <= end["t_host_s"]
    assert not [x for x in res.stimulator.received if x.what == "write" and x.t_s > stop_ev["t_host_s"] + 0.01
                and x.max_current_ma > 0]
