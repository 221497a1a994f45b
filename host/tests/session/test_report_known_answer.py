"""`alfs report`'s summary against a hand calculation (issue 10, "After the session").

A recording is built with the recorder the session uses (SessionRecorder, the session's layout), its content
chosen so that every figure of the summary follows by hand:

* forces: raw frames of the two chips (tangential at 80 Hz, radial at 93.4 Hz) of 8 half-sine pushes of 0.5 s
  every 1.1 s, tangential peak 40 N, radial -0.5 x tangential (peak |radial| 20 N, negative: the peak is of the
  absolute value), through a calibration record of known gains: 8 pushes, 7 cycles of 1.1 s, peaks 40 N / 20 N;
* stimulation: a hand-written list of acknowledged setpoints, a rejected write (ok False: must not count), a
  fault (zeroes the output) and a pause (zeroes it): time stimulating = sum of the segments with I > 0, charge =
  sum(I x PW x f x dt) over them (1 mA x 1 µs = 1 nC), f the profile's 40 Hz;
* one fault with its time and code; duration = last control tick - recording start = 10 s;
* a re-tare during the session (the offset moves by a known force between two pushes): the same figures;
* without a calibration record: the session's confirmed onsets and its ticks' forces.

The hand calculation is the segment table `SEGMENTS` (which current flows from when to when on each channel),
written independently of the acknowledgement rows and events that produce it.
"""
import json
import tomllib

import numpy as np
import pytest

from alfs.link.sensor_link import Received
from alfs.model.parameters import MUSCLE_NAMES
from alfs.protocol.frames import SampleFrame
from alfs.recording.writer import SessionRecorder
from alfs.session.analysis import SessionData
from alfs.session.report import markdown
from alfs.session.sink import session_layout
from alfs.sim.sensor import REPO_ROOT
from alfs.stim.profile import parse_profile

from session_helpers import counts_for, linear_record

T0_S = 100.0                       # host clock at the recording's start
DURATION_S = 10.0
PERIOD_S = 1.1
N_PUSHES = 8
FIRST_ONSET_S = 1.0
PUSH_S = 0.5
PEAK_TANGENTIAL_N = 40.0
RADIAL_PER_TANGENTIAL = -0.5
RATE_TANGENTIAL_HZ = 80.0          # 1.1 s = 88 samples: every push is sampled at the same phase
RATE_RADIAL_HZ = 93.4
FREQUENCY_HZ = 40.0                # the profile's (profiles/sim_participant.toml)
STIM_CHANNELS = (1, 2, 3, 4, 5, 6)
FAULT_AT_S, FAULT_CODE = 6.5, "stale_emg"
PAUSE_AT_S = 9.0

#: Acknowledged writes, times from the start: (t, ok, mA per channel 1-2, µs per channel 1-2).
ACKS = ((2.0, True, (20.0, 5.0), (250.0, 200.0)),
        (3.0, True, (0.0, 15.0), (250.0, 200.0)),
        (5.0, True, (10.0, 15.0), (300.0, 200.0)),
        (5.5, False, (30.0, 30.0), (300.0, 300.0)),   # rejected by the device: not output
        (8.0, True, (12.0, 0.0), (250.0, 200.0)))
#: The hand calculation: per channel, the segments (from, to, mA, µs) during which current flowed.
SEGMENTS = {1: ((2.0, 3.0, 20.0, 250.0), (5.0, FAULT_AT_S, 10.0, 300.0), (8.0, PAUSE_AT_S, 12.0, 250.0)),
            2: ((2.0, 3.0, 5.0, 200.0), (3.0, 5.0, 15.0, 200.0), (5.0, FAULT_AT_S, 15.0, 200.0))}
# ch 1: 20*250*40*1 + 10*300*40*1.5 + 12*250*40*1 nC = 200 + 180 + 120 = 500 µC over 3.5 s, peak 20 mA
# ch 2: 5*200*40*1 + 15*200*40*2 + 15*200*40*1.5 nC = 40 + 240 + 180 = 460 µC over 4.5 s, peak 15 mA


def _onsets_s():
    return FIRST_ONSET_S + PERIOD_S * np.arange(N_PUSHES)


def _tangential_n(t_s):
    """Half-sine pushes of PUSH_S at the onsets, zero in between (times from the start)."""
    f = np.zeros_like(t_s)
    for a in _onsets_s():
        k = (t_s >= a) & (t_s < a + PUSH_S)
        f[k] = PEAK_TANGENTIAL_N * np.sin(np.pi * (t_s[k] - a) / PUSH_S)
    return f


def _sensor_frames(record, drift_from_s=None, drift_counts=(0, 0)):
    """Both chips' sample frames in arrival (time) order; each chip's counts from its own force, shifted by
    `drift_counts` from `drift_from_s` on (the unloaded offset moved: what a re-tare measures)."""
    rows = []
    for chip, rate in ((0, RATE_TANGENTIAL_HZ), (1, RATE_RADIAL_HZ)):
        t = np.arange(0.0, DURATION_S + 1e-9, 1.0 / rate)
        ft = _tangential_n(t)
        for k, (tk, f) in enumerate(zip(t, ft)):
            counts = counts_for(f, RADIAL_PER_TANGENTIAL * f, record)
            shift = drift_counts[chip] if drift_from_s is not None and tk >= drift_from_s else 0
            rows.append((tk, chip, k, counts[chip] + shift))
    rows.sort()
    return [Received(SampleFrame(chip, seq & 0xFFFF, int(t * 1e6), value, 0), T0_S + t + 0.004, T0_S + t,
                     int(t * 1e6)) for t, chip, seq, value in rows]


def _profile():
    d = tomllib.loads((REPO_ROOT / "profiles" / "sim_participant.toml").read_text())
    assert d["stimulation"]["frequency_hz"] == FREQUENCY_HZ      # the hand calculation's f
    return parse_profile(d, "profiles/sim_participant.toml").to_dict()


def _ticks(rec, with_confirmations: bool):
    """One control tick per tangential sample; `onset_confirmed` 0.2 s after each onset (as the streaming
    detector announces it) when asked."""
    t = np.arange(0.0, DURATION_S + 1e-9, 1.0 / RATE_TANGENTIAL_HZ)
    ft = _tangential_n(t)
    confirm = set(np.round((_onsets_s() + 0.2) * RATE_TANGENTIAL_HZ).astype(int).tolist()) if with_confirmations \
        else set()
    for k, (tk, f) in enumerate(zip(t, ft)):
        rec.append("pipeline/ticks", tick_index=k, t_host_s=T0_S + tk, sample_t_host_s=T0_S + tk, chip=0, seq=k,
                   tangential_n=f, radial_n=RADIAL_PER_TANGENTIAL * f,
                   phase_event="onset_confirmed" if k in confirm else "")


def _stimulation(rec):
    pad = (0.0,) * (len(STIM_CHANNELS) - 2)
    for t, ok, ma, us in ACKS:
        rec.append("stim/acks", t_host_s=T0_S + t, acknowledged_ma=list(ma + pad), pulse_width_us=list(us + pad),
                   ok=ok)
    rec.event("operator", "arm", "armed by the operator", source="operator", t_host_s=T0_S + 1.9)
    rec.event("fault", FAULT_CODE, "no EMG chunk for 250 ms", source="emg", t_host_s=T0_S + FAULT_AT_S)
    rec.event("operator", "resume", "re-armed after the fault", source="operator", t_host_s=T0_S + 7.9)
    rec.event("operator", "pause", "space: stimulation paused", source="operator", t_host_s=T0_S + PAUSE_AT_S)


class _Clock:
    def __init__(self, t):
        self.t = t

    def __call__(self):
        return self.t


def _write(path, with_calibration: bool = True, retare_at_s=None, drift_n=(0.0, 0.0)):
    """The recording; with `retare_at_s`, the offset drifts by `drift_n` from then on and a re-tare during the
    session (session/retares) records the new offset from the first frame after it."""
    record = linear_record()
    clock = _Clock(T0_S)
    rec = SessionRecorder(path, session_layout((), STIM_CHANNELS, MUSCLE_NAMES), profile=_profile(),
                          calibration=record.to_dict() if with_calibration else None,
                          attrs={"session_settings": json.dumps({"sensor": {"rim_radius_m": 0.27}})},
                          clock=clock, threaded=False, max_flush_gap_s=60.0).open()     # clock jumps 10 s
    drift_counts = tuple(int(round(c)) for c in record.sensitivity_counts_per_n @ np.asarray(drift_n, float))
    frames = _sensor_frames(record, retare_at_s, drift_counts)
    for rx in frames:
        rec.sensor_frame(rx)
    if retare_at_s is not None:
        first = next(i for i, rx in enumerate(frames) if rx.t_host_s >= T0_S + retare_at_s)
        rec.append("session/retares", frame_index=first, offset_counts=list(record.offset_counts + drift_counts),
                   drift_n=list(drift_n))
    _ticks(rec, with_confirmations=not with_calibration)
    _stimulation(rec)
    clock.t = T0_S + DURATION_S
    rec.close()
    return path


def _hand_stimulation():
    """(time stimulating s, charge µC, peak mA) per channel from the segment table."""
    out = {}
    for ch in STIM_CHANNELS:
        seg = SEGMENTS.get(ch, ())
        out[ch] = (sum(b - a for a, b, _, _ in seg),
                   sum(ma * us * FREQUENCY_HZ * (b - a) for a, b, ma, us in seg) / 1000.0,   # nC -> µC
                   max((ma for _, _, ma, _ in seg), default=0.0))
    return out


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    return SessionData.load(_write(tmp_path_factory.mktemp("ka") / "session.h5"))


def test_duration_pushes_and_cycle_time(session):
    s = session.summary()
    assert s["duration_s"] == pytest.approx(DURATION_S, abs=1e-9)            # float sums only
    assert s["pushes"] == N_PUSHES
    mean, sd = s["cycle_s"]
    # every push is sampled at the same phase (88 samples a period) and the 7 Hz filter's ringing has died
    # out (< 1e-6 of the step) 0.6 s after a push: the onset-to-onset times are the period to 1e-4 s
    assert mean == pytest.approx(PERIOD_S, abs=1e-4) and sd < 1e-4
    assert len(session.cycles()) == N_PUSHES - 1


def test_peak_forces_are_the_pushes_peaks(session):
    s = session.summary()
    # tangential: a sample falls on each peak; the zero-phase 7 Hz Butterworth passes the half-sine's
    # content (below ~4 Hz, gain > 0.9999) and takes off only what its kinks add above 7 Hz (far from the
    # peak): 1 %. Radial: held at the tangential chip's samples, the nearest radial sample is within half its
    # 10.7 ms period of a peak (cos(pi 5.35 ms / 0.5 s) = 0.9994), the same filter: 1 %.
    assert s["peak_tangential_n"] == pytest.approx(PEAK_TANGENTIAL_N, rel=0.01)
    assert s["peak_radial_n"] == pytest.approx(abs(RADIAL_PER_TANGENTIAL) * PEAK_TANGENTIAL_N, rel=0.01)


def test_stimulation_time_charge_and_peak_per_channel(session):
    hand = _hand_stimulation()
    stim = {c.channel: c for c in session.summary()["stimulation"]}
    assert sorted(stim) == list(STIM_CHANNELS)
    for ch, (time_s, charge_uc, peak_ma) in hand.items():
        c = stim[ch]
        # piecewise-constant output: sums of products of the recorded numbers, exact to rounding
        assert c.time_s == pytest.approx(time_s, abs=1e-9), ch
        assert c.charge_uc == pytest.approx(charge_uc, rel=1e-9, abs=1e-9), ch
        assert c.peak == pytest.approx(peak_ma, abs=1e-12), ch
        assert c.unit == "mA"
    assert stim[1].muscle == "AD" and stim[2].muscle == "PD"


def test_faults(session):
    faults = session.summary()["faults"]
    assert [(f["code"], f["source"]) for f in faults] == [(FAULT_CODE, "emg")]
    assert faults[0]["t_host_s"] - session.t0_s == pytest.approx(FAULT_AT_S, abs=1e-9)


def test_markdown_shows_the_same_figures(session):
    md = markdown(session, "x.png")
    hand = _hand_stimulation()
    assert f"| duration | {DURATION_S:.1f} s |" in md and f"| pushes | {N_PUSHES} |" in md
    assert f"| cycle time | {PERIOD_S:.3f} +- 0.000 s |" in md
    for ch in (1, 2):
        time_s, charge_uc, peak = hand[ch]
        assert f"| {time_s:.1f} s | {peak:.1f} mA |" in md and f"| {charge_uc / 1000:.3f} mC |" in md
    assert f"`{FAULT_CODE}` (emg)" in md


def test_without_calibration_the_sessions_own_onsets_and_forces(tmp_path):
    """No calibration record: the onsets the session confirmed (0.2 s after each onset: the same period) and
    the forces its ticks used (the half-sines as sampled: the peak exactly)."""
    s = SessionData.load(_write(tmp_path / "nocal.h5", with_calibration=False)).summary()
    assert s["pushes"] == N_PUSHES
    mean, sd = s["cycle_s"]
    assert mean == pytest.approx(PERIOD_S, abs=1e-9) and sd < 1e-9
    t = np.arange(0.0, DURATION_S + 1e-9, 1.0 / RATE_TANGENTIAL_HZ)
    assert s["peak_tangential_n"] == pytest.approx(np.max(_tangential_n(t)), abs=1e-12)
    assert s["peak_radial_n"] == pytest.approx(abs(RADIAL_PER_TANGENTIAL) * np.max(_tangential_n(t)), abs=1e-12)
    hand = _hand_stimulation()
    assert [c.charge_uc for c in s["stimulation"]] == pytest.approx([hand[ch][1] for ch in STIM_CHANNELS])


def test_a_retare_during_the_session_converts_from_its_frame_on(tmp_path):
    """The unloaded offset moves by 10 N tangential / 5 N radial at 5.0 s (between two pushes) and the
    session re-tares (key r): from that frame on the session converted with the new offset, so must the
    report. Without it the forces after 5.0 s would read 10 N high (peak 50 N, a push that never ends)."""
    s = SessionData.load(_write(tmp_path / "retare.h5", retare_at_s=5.0, drift_n=(10.0, 5.0))).summary()
    assert s["pushes"] == N_PUSHES
    assert s["cycle_s"][0] == pytest.approx(PERIOD_S, abs=1e-4)
    assert s["peak_tangential_n"] == pytest.approx(PEAK_TANGENTIAL_N, rel=0.01)        # as the first test
    assert s["peak_radial_n"] == pytest.approx(abs(RADIAL_PER_TANGENTIAL) * PEAK_TANGENTIAL_N, rel=0.01)
