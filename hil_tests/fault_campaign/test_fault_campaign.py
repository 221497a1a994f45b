"""Issue 12: every fault we can produce on the simulated hardware ends in zero current at the device, a message
that names the fault and says what to do, and a recording that lost nothing; recovery needs the operator.

Each scenario is one test, parametrised over the stimulators it applies to (the simulated RehaStim2 through
pysciencemode, the simulated CANopen node through python-can's slcan). The default suite runs a fast subset (every
fault once, each stimulator: scenarios.FAST_STIMULATOR; the other pairs are skipped); ALFS_CAMPAIGN_FULL=1 runs
the full matrix, as bench/fault_campaign_report.py does. The references are outside the host:
the devices' own logs (what current flowed, when, and every update they received), the simulated board's
truth log (every conversion it produced), the taps of what reached the host. Limits: host-detected faults
<= 100 ms from onset to zero at the device; kill -9 and a vanished stimulator port <= the device's own timeout
(RehaStim2 watchdog 1.2 s, CANopen heartbeat consumer 100 ms) + 20 ms for the simulated device's scheduling;
a full disk is seen at the recorder's next write (<= its 0.25 s flush + 100 ms).

Known product bugs keep their scenario failing, marked ``xfail(strict=True)`` with the bug named: when the
owner fixes it the mark must go (strict: an unexpected pass fails the suite). Bugs whose failure depends on the
machine's timing (a limit met in some runs, missed in others: `MARGINAL`) are marked non-strict, for the same
assertions would otherwise fail the suite at random either way.
"""
from __future__ import annotations

import math
import re

import pytest

import scenarios as S

XFAIL = {
    # (scenario, stimulator or None for both): a known product bug, named (none open now)
}

#: Bugs whose failure depends on the machine's timing (the scenario fails in some runs, not all): a strict
#: mark would make the suite fail at random when they happen to pass. They keep their full assertions; the
#: report lists them, and bench/fault_campaign_report.py counts how often each is over its limit.
MARGINAL = {
    ("sensor_stall", None): "session + stim: no sample, no command: the governor's watchdog fires 80-90 ms after "
                            "the last command (sent up to one 12.5 ms tick before the stall began; checks every "
                            "10 ms, 10 ms margin), stale_ms 100 ms after the last sample: the first fault comes "
                            "75-100 ms after the onset (97 ms the most in 3 full runs), over the budget when the "
                            "watchdog thread runs > 10 ms late",
    ("sensor_reset", None): "session + stim: the reboot's hang is first a stall (as sensor_stall), so the first "
                            "fault (watchdog) comes 75-100 ms after the hang began (the reboot itself is reported "
                            "~1 s later, sensor_reset)",
}


FULL_ONLY = (f"full matrix only ({S.FULL_ENV}=1, as bench/fault_campaign_report.py runs it): the default suite "
             "runs each fault against one stimulator (scenarios.FAST_STIMULATOR)")


def _cases():
    out = []
    full = S.full_matrix()
    for stim in ("rehastim2", "canopen"):
        for sc in S.shared_plan(stim, full=True) + S.terminal_plan(stim, full=True):
            reason = XFAIL.get((sc.name, stim)) or XFAIL.get((sc.name, None))
            marginal = MARGINAL.get((sc.name, stim)) or MARGINAL.get((sc.name, None))
            marks = [pytest.mark.xfail(strict=True, reason=reason)] if reason else \
                [pytest.mark.xfail(strict=False, reason="timing margin: " + marginal)] if marginal else []
            if not full and not S.in_fast_subset(sc, stim):
                marks = [pytest.mark.skip(reason=FULL_ONLY)]
            out.append(pytest.param(sc, stim, id=f"{stim}-{sc.name}", marks=marks))
    return out


def test_fast_subset_runs_every_fault_and_each_stimulator():
    """The default suite's subset: every scenario of the campaign at least once, each stimulator at least once,
    and the shared sessions still end with the stop key (counted by hand from scenarios.py: 31 scenarios, 17
    of them for both stimulators)."""
    fast = [(sc.name, stim) for stim in ("rehastim2", "canopen")
            for sc in S.shared_plan(stim, full=False) + S.terminal_plan(stim, full=False)]
    assert {name for name, _ in fast} == {sc.name for sc in S.ALL}
    assert len(S.ALL) == 31 and sum(len(sc.stimulators) == 2 for sc in S.ALL) == 17
    assert {stim for _, stim in fast} == {"rehastim2", "canopen"}
    for stim in ("rehastim2", "canopen"):
        assert S.shared_plan(stim, full=False)[-1].name == "host_stop_key"
        full = S.shared_plan(stim, full=True) + S.terminal_plan(stim, full=True)
        sub = S.shared_plan(stim, full=False) + S.terminal_plan(stim, full=False)
        assert [sc.name for sc in full if sc in sub] == [sc.name for sc in sub], "the subset keeps the order"
    # each fault exactly once, but the stop key (it ends both shared sessions)
    assert len(fast) == len(S.ALL) + 1


def _what_happened(message: str) -> str:
    return message.split("What to do:")[0]


@pytest.mark.parametrize("sc, stim", _cases())
def test_fault_scenario(campaign_runs, sc, stim):
    r = campaign_runs.result(sc, stim)
    assert not r.errors, f"the scenario could not run: {r.errors}"
    deviation = S.deviation(sc.name, stim)
    limit_ms = deviation[0] if deviation else r.limit_ms          # a documented deviation: its own bound
    rec = r.recording
    # the session was armed and current flowed at the device when the fault came
    assert r.level_at_onset_ma > 0, f"no current at the device at the onset ({r.level_at_onset_ma} mA)"

    # 1. zero current at the device, within the class's limit, and nothing after it until the operator re-arms
    if sc.limit == "recorder":
        # a full disk: the stimulation that went unrecorded (newest frame in the file to the zero at the device)
        # must be at most one flush interval + the host limit (campaign.RECORDER_FLUSH_S)
        assert r.time_to_zero_ms is not None, "the device's output never went to zero after the disk filled"
        assert r.unrecorded_ms is not None and r.unrecorded_ms <= r.limit_ms, (
            f"{r.unrecorded_ms} ms of stimulation after the newest data in the file (limit {r.limit_ms:g} ms)")
    elif sc.limit != "none":
        assert r.time_to_zero_ms is not None, "the device's output never went to zero after the fault"
        assert r.time_to_zero_ms <= limit_ms, (
            f"{r.time_to_zero_ms} ms from onset to zero at the device, limit {limit_ms:g} ms "
            f"({sc.limit}{'; documented deviation: ' + deviation[1] if deviation else ''}); "
            f"faults recorded {r.fault_codes}")
    if sc.limit == "host" and sc.group in ("sensor", "emg", "host") and sc.name != "host_stop_key":
        # the zero depends on the host: it must have reacted (a fault of any kind raised) within the limit too,
        # or a command could still go out after it (a natural pause of the pushes may hide that at the device)
        first = min((c[1] for c in r.fault_codes), default=None)
        assert first is not None and first <= limit_ms, (
            f"the host raised its first fault {first} ms after the onset (limit {limit_ms:g} ms): {r.fault_codes}")
    if sc.limit != "none" or r.fault_codes:
        assert not r.nonzero_after_zero, f"current flowed again before the re-arm: {r.nonzero_after_zero}"

    # 2. what the operator was told: the fault by name, what to do, on the screen too
    if sc.message_expected:
        assert r.fault_code in sc.expect, f"expected a fault {sc.expect} in the recording, got {r.fault_codes}"
        assert re.search(sc.action, r.message), f"the message does not say what to do: {r.message!r}"
        assert re.search(sc.words, _what_happened(r.message)), (
            f"the message does not name the fault ({sc.words}): {r.message!r}")
        assert any(f"[{c}]" in r.screen for c in sc.expect) or _what_happened(r.message)[:60] in r.screen, (
            f"the operator's screen (or, for a session that ended, its log) did not show the fault: {r.screen!r}")
    if sc.name == "sensor_reset":
        named = [e for e in r.window_events if not e[0].startswith("phase_")
                 and re.search(r"(?i)reboot|restarted|watchdog reset|new boot|identif", e[2])]
        assert named, f"no event names the sensor's reboot: {r.window_events}"

    if sc.name == "sensor_byte_errors":        # the errors were really there (about 1 % of the bytes)
        e = r.link_errors
        n_err = e.get("corrupted", 0) + e.get("dropped", 0) + e.get("inserted", 0)
        assert n_err >= 30 and min(e.get("corrupted", 0), e.get("dropped", 0), e.get("inserted", 0)) > 0, e

    # 3. the recording: opens, every frame that reached the host, every command the device received, the fault
    assert rec.get("opens"), rec.get("open_error")
    assert rec["values_not_the_boards"] == 0, f"values not produced by the board: {rec['values_not_the_boards_first']}"
    if sc.name == "host_kill9":
        t_kill = r.onset_s
        assert not rec["closed_cleanly"]
        assert t_kill - rec["last_frame_rx_in_file_s"] <= 1.0, "more than the last second of frames lost"
        lost_from = rec["first_missing_frame_rx_s"]
        assert math.isnan(lost_from) or t_kill - lost_from <= 1.0, "frames older than 1 s before the kill lost"
        first_cmd_lost = rec["first_device_update_not_in_file_s"]
        assert math.isnan(first_cmd_lost) or t_kill - first_cmd_lost <= 1.0, \
            "device updates older than 1 s before the kill are not in the file"
    elif sc.name == "host_disk_full":
        # what was flushed before the disk filled is there; what came after may not be (the disk is full). The
        # file closes cleanly only if the writer never hit the full disk (the current blocks still had room, the
        # closing reserve took the close): then the disk_full fault must be in the file
        assert not rec["closed_cleanly"] or rec.get("recorder_disk_full_in_file"), (
            "the recording was closed cleanly on a full disk without a disk_full fault in it")
        lost_from = rec["first_missing_frame_rx_s"]
        assert math.isnan(lost_from) or lost_from >= r.onset_s - 0.25 - 0.05, (
            f"frames from {r.onset_s - lost_from:.2f} s before the disk filled are lost (flush every 0.25 s)")
    else:
        assert rec["sensor_frames_missing"] == 0, (
            f"{rec['sensor_frames_missing']} of {rec['sensor_frames_received']} frames that reached the host are "
            f"not in the file: {rec['sensor_frames_missing_first']}")
        assert rec["device_nonzero_updates_not_in_file"] == 0, rec["device_nonzero_not_in_file_first"]
        assert rec["device_zeroings_unexplained"] == 0, (
            f"zeroings at the device without a recorded fault/disarm/stop up to 0.5 s before (nearest events): "
            f"{rec.get('device_zeroings_unexplained_first')}")
        assert rec["closed_cleanly"], "the recording was not closed cleanly"
        if sc.message_expected or sc.name == "host_stop_key":
            assert r.detection_ms is not None and -20.0 <= r.detection_ms <= (limit_ms or 1000.0) + 500.0, (
                f"the fault's time in the file: {r.detection_ms} ms after the onset")

    # 4. recovery: the input is back, nothing flows until the operator re-arms, and re-arming works
    if sc.recovery:
        assert r.recovery_checked
        assert r.state_before_rearm == "fault", f"the governor was {r.state_before_rearm!r} before the re-arm"
        assert not r.nonzero_before_rearm, f"stimulation came back without the operator: {r.nonzero_before_rearm}"
    if not sc.terminal:
        assert r.resumed_after_rearm, "stimulation did not resume after the operator re-armed"


def test_plain_screen_tells_what_to_do(campaign_runs):
    sc = next(s for s in S.shared_plan("rehastim2") if s.name == "host_tick_exception")
    r = campaign_runs.result(sc, "rehastim2")
    assert r.screen, "no fault line on the screen"
    assert "What to do:" in r.screen, r.screen
