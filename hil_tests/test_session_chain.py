"""The live session end to end on the simulated chain: the product firmware on the simulated Uno driven by
the reference cycle, the simulated EMG amplifier over LSL (loopback config), the in-process simulated
stimulator (its log of every update is the reference; the simulated RehaStim2 process through the real driver
is test_session_rehastim2.py's).

Known answers come from outside the session: the tables built offline (what each muscle needs at each
phase), the simulator's schedule (the true phase at every moment), the simulated board's truth log (every
conversion it produced), the simulated stimulator's own log (every update it received), the profile's caps.
Timing thresholds of the session are relaxed (stale force 300 ms, watchdog 250 ms): these tests check
correctness on a shared machine, not timing (bench/bench_session.py measures that).
"""
import io
import math

import numpy as np
import pytest

from alfs.model.parameters import MUSCLE_NAMES
from alfs.recording.reader import open_recording
from alfs.stim.mapping import map_unchecked

RELAXED = {("force", "stale_ms"): 300.0, ("stimulation", "watchdog_ms"): 250.0, ("emg", "stale_ms"): 500.0}


def _rearm(session, elapsed_s):
    """An operator who re-arms after a fault (a loaded machine can stall the simulated board's pty for longer
    than the stale-force limit; the tests below leave the start ramp after every arm out)."""
    if session.state == "fault":
        session.arm("test: re-arm after a timing fault")


def _run(tmp, **kw):
    from alfs.session.demo import run_demo
    return run_demo(kw.pop("duration_s", 7.0), tmp, plain=True, report=kw.pop("report", False),
                    stream=io.StringIO(), progress=False, changes={**RELAXED, **kw.pop("changes", {})},
                    during=_rearm, stimulator=kw.pop("stimulator", "sim"), **kw)


def _arm_times(res):
    with open_recording(res.paths["recording"]) as r:
        return sorted(e["t_host_s"] for e in r.table("events/log").rows() if e["code"] == "arm")


@pytest.fixture(scope="module")
def full_run(tmp_path_factory, product_elf):
    return _run(tmp_path_factory.mktemp("full"), fusion="full", report=True)


@pytest.fixture(scope="module")
def assist_run(tmp_path_factory, product_elf):
    return _run(tmp_path_factory.mktemp("assist"), duration_s=8.0)


def _writes(res):
    """What the simulated RehaStim2 received (its own log of every StartChannelListMode update)."""
    return res.device_updates()


def test_stimulator_follows_the_expected_muscles_in_the_expected_phases(full_run):
    """Known answer from the tables: fold what the simulated stimulator received by the true phase of the
    simulated person's cycle; each channel's profile over the cycle must match the profile's mapping of the
    tables' activation of its muscle `lead` ahead (r >= 0.7, peak within 10 % of the cycle); muscles the
    tables leave below the dead band get nothing."""
    res = full_run
    t, cur = _writes(res)
    assert len(t) > 200
    tab, prof = res.control.tables, res.profile
    lead_pct = 100.0 * res.settings.phase.lead_ms / 1e3 / res.control.period_s
    arms = np.array(_arm_times(res))
    since_arm = t - arms[np.maximum(np.searchsorted(arms, t, side="right") - 1, 0)]
    sel = since_arm > prof.ramp_s + 0.5                      # after each start ramp
    phase = res.schedule.phase_at(t[sel] - res.t_release_s)
    ok = ~np.isnan(phase)
    bins = (phase[ok] // 5).astype(int)
    grid = np.arange(2.5, 100.0, 5.0)
    checked = 0
    for i, c in enumerate(prof.channels):
        j = MUSCLE_NAMES.index(c.muscle)
        got = np.array([cur[sel][ok][bins == b, i].mean() for b in range(20)])
        act = np.interp((grid + lead_pct) % 100.0, np.append(tab.phase_pct, 100.0),
                        np.append(tab.activation[:, j], tab.activation[0, j]))
        want = np.array([map_unchecked(min(1.0, a), c.threshold_ma, c.max_comfortable_ma, prof.dead_band)
                         for a in act])
        if want.max() == 0.0:
            assert got.max() == 0.0, f"{c.muscle}: stimulated though the tables never ask for it"
            continue
        r = np.corrcoef(got, want)[0, 1]
        peak_shift = abs((int(np.argmax(got)) - int(np.argmax(want)) + 10) % 20 - 10)
        assert r >= 0.7, f"{c.muscle}: r = {r:.2f} between received and expected intensity over the cycle"
        assert peak_shift <= 2, f"{c.muscle}: peak {peak_shift * 5} % of the cycle away from the tables'"
        checked += 1
    assert checked >= 4


def test_never_above_a_cap(full_run, assist_run):
    for res in (full_run, assist_run):
        _, cur = _writes(res)
        caps = np.array([res.caps[c.channel][0] for c in res.profile.channels])
        assert cur.max(axis=0).tolist() <= caps.tolist()
        assert np.all(cur <= caps[None, :] + 1e-9)
        comfort = np.array([c.max_comfortable_ma for c in res.profile.channels])
        assert np.all(caps <= comfort)


def test_recording_holds_every_frame_the_simulator_produced(full_run):
    res = full_run
    rows = np.genfromtxt(res.paths["truth"], delimiter=",", names=True)
    with open_recording(res.paths["recording"]) as r:
        s = r.table("sensor/samples")
        got = {(int(c), int(q)) for c, q, f in zip(s.chip, s.seq, s.flags) if not int(f) & 1}
        assert r.closed_cleanly
    produced = {(int(c), int(i) & 0xFFFF): u for c, i, u, co in
                zip(rows["chip"], rows["index"], rows["ready_us"], rows["clocked_out"]) if co}
    last = max(u for k, u in produced.items() if k in got)
    expected = {k for k, u in produced.items() if u <= last}
    assert len(expected) > 1000
    assert expected - got == set()
    # and at most the frames that were in the simulated UART when it was frozen are beyond
    assert len(produced) - len(expected) <= 3
    assert res.accounting.ok, res.accounting.lines()


def test_every_command_accounted(full_run, assist_run):
    for res in (full_run, assist_run):
        acc = res.accounting
        assert acc.writes == acc.device_received and acc.writes_unmatched == 0
        assert acc.commands_armed == acc.writes + acc.held + acc.superseded and acc.superseded >= 0
        assert acc.emg_recorded == acc.emg_sent > 0


def test_replay_reproduces_the_decisions_exactly(full_run, assist_run):
    from alfs.session.replay import replay
    for res in (full_run, assist_run):
        rep = replay(res.paths["recording"], control=res.control)
        assert rep.n_ticks > 400
        assert rep.exact, rep.mismatches
        # the governor re-run on the recorded command times governs exactly what the session governed
        assert rep.governor is not None and rep.mismatches["governed_ma"] == 0
        assert rep.mismatches["governed_pulse_width_us"] == 0 and rep.mismatches["governor_state"] == 0
        with open_recording(res.paths["recording"]) as r:
            gov_ma = np.asarray(r.table("stim/commands").governed_ma)
        assert np.array_equal(rep.governor.governed_ma, gov_ma) and np.count_nonzero(gov_ma) > 100
    # with other settings the same inputs give other decisions
    other = replay(assist_run.paths["recording"], {("control", "fusion"): "full"}, control=assist_run.control)
    assert other.mismatches["fused_activation"] > 100 and other.mismatches["phase_pct"] == 0
    assert other.mismatches["governed_ma"] > 100       # and the governor would have stimulated otherwise


def test_assist_as_needed_stimulates_the_deficit_of_the_simulated_person(assist_run):
    """The simulated person produces 40 % of the required activation; the session's voluntary estimate
    (EMG envelope / MVC, filed by phase) must find about that, and stimulate about the remaining 60 %."""
    res = assist_run
    with open_recording(res.paths["recording"]) as r:
        tk = r.table("pipeline/ticks")
        conf = tk.phase_confidence
        req, vol, tgt = tk.required_activation, tk.voluntary_activation, tk.fused_activation
        unfaulted = tk.fault_kind == ""
    sel = (conf >= 0.5) & np.all(np.isfinite(vol), axis=1) & unfaulted      # the ticks that may stimulate
    sel[: len(sel) // 3] = False                       # the profile learns over the first cycles
    big = sel[:, None] & (req > 0.3)
    ratio = vol[big] / req[big]
    assert big.sum() > 50
    assert 0.2 < np.median(ratio) < 0.6                 # 0.4 set; the envelope smooths the peaks
    assert np.allclose(tgt[sel], np.clip(req[sel] - vol[sel], 0, 1))


def test_report_written(full_run):
    md = full_run.paths["report_md"].read_text()
    assert "## Stimulation per channel" in md and "| 1 | AD |" in md
    png = full_run.paths["report_png"]
    assert png.stat().st_size > 20000 and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
