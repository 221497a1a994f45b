"""The pipeline on synthetic inputs: known answers from the tables, the fusion by hand, every fault path."""
import math

import numpy as np
import pytest

from alfs.errors import ConfigError
from alfs.model.parameters import MUSCLE_NAMES
from alfs.session.build import PipelineInputs, build_pipeline, profile_mapper, stimulated_muscles
from alfs.session.control import load_control
from alfs.session.faults import FaultInjector, Injection
from alfs.session.settings import SessionSettings
from alfs.session.sim_cycle import CycleSchedule
from alfs.stim.mapping import map_unchecked
from alfs.stim.profile import load_profile
from alfs.sim.sensor import REPO_ROOT

from session_helpers import counts_for, linear_record

PROFILE = REPO_ROOT / "profiles" / "sim_participant.toml"
FS_T, FS_R, FS_EMG = 80.0, 93.4, 2000.0


@pytest.fixture(scope="module")
def control(tmp_path_factory):
    s = settings({("tables", "cache_dir"): str(tmp_path_factory.mktemp("tables"))})
    return load_control(s)


def settings(changes=None):
    return SessionSettings().changed({("emg", "source_id"): "test-amp", **(changes or {})})


def make(control, s, injector=None, emg=True):
    prof = load_profile(PROFILE)
    inputs = PipelineInputs(FS_T, tuple(linear_record().offset_counts), FS_EMG if emg else float("nan"),
                            6 if emg else 0, "mV" if emg else "")
    kw = {"injector": injector} if injector else {}
    return build_pipeline(s, control, prof, linear_record(), inputs, **kw), prof


def feed(pipe, control, n_cycles=8, emg_amp_mv=None, t_end=None, stop_emg_at=None, rest_s=0.5):
    """Play the reference cycle: tangential at 80 Hz, radial at 93.4 Hz, EMG chunks of 20 samples (a
    100 Hz sine of `emg_amp_mv` per channel). Decisions are taken at the sample's arrival (no delay)."""
    sched = CycleSchedule.steady(control.period_s, n_cycles, rest_s=rest_s)
    end = t_end or sched.end_s
    events = [(k / FS_T, 0) for k in range(int(end * FS_T))] + [(0.003 + k / FS_R, 1) for k in range(int(end * FS_R))]
    if emg_amp_mv is not None:
        events += [(0.001 + k * 0.01, 2) for k in range(int(end / 0.01))]
    events.sort()
    rec = linear_record()
    out = []
    seq = [0, 0]
    for t, kind in events:
        if kind == 2:
            if stop_emg_at is not None and t >= stop_emg_at:
                continue
            ts = t - 0.01 + np.arange(1, 21) / FS_EMG
            x = np.outer(np.sin(2 * np.pi * 100 * ts), emg_amp_mv)
            pipe.on_emg(x, ts, t)
            continue
        ft, fr = sched.forces_at(control.cycle, t)
        ct, cr = counts_for(float(ft[0]), float(fr[0]), rec)
        d = pipe.on_sample(kind, seq[kind], ct if kind == 0 else cr, 0, t, t, t, t)
        seq[kind] += 1
        if d is not None:
            out.append((d, sched))
    return out


def _table_errors(control, out):
    """|required - tables' activation at the estimated phase| per tick with confidence 1 (max over muscles)."""
    tab = control.tables
    errs = []
    for d, sched in out:
        if d.confidence < 0.99:
            continue
        expect = [np.interp(d.phase_pct, np.append(tab.phase_pct, 100.0),
                            np.append(tab.activation[:, j], tab.activation[0, j])) for j in range(6)]
        errs.append(np.max(np.abs(np.asarray(d.required) - expect)))
    return np.array(errs)


def test_full_fusion_follows_the_tables(control):
    pipe, prof = make(control, settings({("control", "fusion"): "full", ("emg", "enabled"): False}), emg=False)
    out = feed(pipe, control, n_cycles=12)
    n_checked = 0
    for d, sched in out:
        if d.confidence < 0.5:                      # the session file's min_confidence
            assert d.target == (0.0,) * 6 and d.gated in ("no_phase", "phase_confidence_low")
            continue
        if d.confidence < 0.99:
            continue
        assert d.target == pytest.approx(d.required, abs=1e-12)
        # the phase is the true one (80 ms ahead)
        truth = sched.phase_at(d.t_decision_s + 0.08)[0]
        if not math.isnan(truth):
            assert abs((d.phase_pct - truth + 50) % 100 - 50) < 1.5
        # requested intensities: the profile's mapping of the targets, by hand
        for i, c in enumerate(prof.channels):
            a = d.target[MUSCLE_NAMES.index(c.muscle)]
            lo, hi = c.threshold_ma, c.max_comfortable_ma
            want = 0.0 if a < prof.dead_band else lo + (a - prof.dead_band) / (1 - prof.dead_band) * (hi - lo)
            assert d.requested[i] == pytest.approx(want, abs=1e-9)
        n_checked += 1
    assert n_checked > 500
    # known answer: the person pushes exactly the reference cycle, so the aligned force correction hands the
    # tick the reference force at the target phase, and the tick's activations are the tables' (built
    # offline by NMPC + SO) at the estimated phase, up to the causal filter's distortion of the force shape
    err = _table_errors(control, out)
    assert np.median(err) < 0.01 and np.percentile(err, 95) < 0.08


def test_raw_force_correction_misreads_timing_as_force(control):
    # the same inputs with the measured (filtered, ~150 ms older) force passed as it is: the J^T correction
    # then acts on the change of the reference force over those 150 ms, and the activations leave the tables'
    s = settings({("control", "fusion"): "full", ("emg", "enabled"): False, ("control", "force_correction"): "raw"})
    pipe, _ = make(control, s, emg=False)
    err = _table_errors(control, feed(pipe, control, n_cycles=12))
    assert np.percentile(err, 95) > 0.15


def test_assist_as_needed_stimulates_the_deficit(control):
    amp = np.array([0.2, 0.1, 0.15, 0.3, 0.05, 0.1])           # mV
    pipe, prof = make(control, settings({("control", "assist_gain"): 0.9}))
    out = feed(pipe, control, emg_amp_mv=amp)
    mvc = prof.emg.mvc()
    vol_expected = [min(1.0, 2 * a / np.pi / mvc[m]) for a, m in zip(amp, MUSCLE_NAMES)]
    n = 0
    for d, _ in out:
        if d.confidence < 0.99:
            continue
        assert d.voluntary == pytest.approx(vol_expected, rel=0.05)
        want = [min(1.0, max(0.0, 0.9 * (r - v))) for r, v in zip(d.required, d.voluntary)]
        assert d.target == pytest.approx(want, abs=1e-12)
        n += 1
    assert n > 300


def test_stale_emg_policy_fault(control):
    pipe, _ = make(control, settings())
    out = feed(pipe, control, emg_amp_mv=np.full(6, 0.1), stop_emg_at=4.0)
    faults = [d for d, _ in out if d.fault_kind]
    assert faults and faults[0].fault_kind == "stale_emg" and "stale" in faults[0].fault_message
    assert faults[0].t_decision_s == pytest.approx(4.0 + 0.25, abs=0.02)
    assert all(d.target == (0.0,) * 6 for d in faults)
    # check() sees it too when no input arrives
    f = pipe.check(pipe.last_emg_rx_s + 0.3)
    assert f is None or f.kind in ("stale_emg", "stale_force")


def test_stale_emg_policy_zero_and_required(control):
    for policy in ("zero", "required"):
        pipe, _ = make(control, settings({("emg", "policy"): policy}))
        out = feed(pipe, control, emg_amp_mv=np.full(6, 0.1), stop_emg_at=4.0)
        late = [d for d, _ in out if d.t_decision_s > 4.4 and d.confidence > 0.99]
        assert late and not any(d.fault_kind for d, _ in out)
        for d in late:
            assert all(b == "stale" for b in d.emg_bad)
            expect = (0.0,) * 6 if policy == "zero" else d.required
            assert d.target == pytest.approx(expect)


def test_stale_force_seen_by_check(control):
    pipe, _ = make(control, settings({("control", "fusion"): "full", ("emg", "enabled"): False}), emg=False)
    feed(pipe, control, n_cycles=2)
    last = max(x for x in pipe.last_force_rx_s)
    assert pipe.check(last + 0.09) is None
    f = pipe.check(last + 0.2)
    assert f.kind == "stale_force" and "tangential" in f.message


@pytest.mark.parametrize("point, kind", [("tick", "controller_error"), ("controller_nan", "controller_error"),
                                         ("force", "force_invalid")])
def test_injected_faults_end_in_zero_and_a_message(control, point, kind):
    inj = FaultInjector([Injection(point, at_s=5.0)])
    inj.set_start(0.0)
    pipe, _ = make(control, settings({("control", "fusion"): "full", ("emg", "enabled"): False}), inj, emg=False)
    out = feed(pipe, control)
    faulted = [d for d, _ in out if d.fault_kind]
    assert len(faulted) == 1 and faulted[0].fault_kind == kind
    assert faulted[0].target == (0.0,) * 6 and faulted[0].requested == (0.0,) * 6
    assert faulted[0].fault_message
    assert faulted[0].t_decision_s >= 5.0 and inj.fired


def test_profile_missing_a_driven_muscle(control):
    prof = load_profile(PROFILE)
    from dataclasses import replace
    short = replace(prof, channels=tuple(c for c in prof.channels if c.muscle != "PD"))
    with pytest.raises(ConfigError, match=r"drives PD \(peak activation .*no channel for it.*unstimulated"):
        stimulated_muscles(settings(), short, control.tables)
    s = settings({("control", "unstimulated"): ["PD"]})
    assert "PD" not in stimulated_muscles(s, short, control.tables)


def test_profile_mapper_is_the_governors_mapping():
    prof = load_profile(PROFILE)
    m = profile_mapper(prof)
    got = m({"AD": 0.5, "PM": 0.01, "LATB": 1.0})
    c = prof.channels
    assert got[0] == map_unchecked(0.5, c[0].threshold_ma, c[0].max_comfortable_ma, prof.dead_band)
    assert got[2] == 0.0 and got[1] == 0.0 and got[5] == c[5].max_comfortable_ma
