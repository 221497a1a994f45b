"""`alfs analyze SESSION.h5` runs the paper's model step (issue 10, "Acquisition only"): the recording has no
joint kinematics, so the model runs on the mean cycle's measured forces with the joint angles of the session's
reference cycle, and the estimated activations (EMA) are correlated with the EMG envelopes (MMA).

The recording is built here with the session's recorder: pushrim forces of the reference cycle repeated at
its period, and six EMG channels whose activation is a known bump per muscle at a known phase. Known answers:

* the estimator is given the reference cycle (not joint angles), the session's objective and force bound,
  and the mean cycle's forces (their peak the reference cycle's);
* an estimator returning the generating bumps gives EMA-MMA r close to 1 for every muscle (the envelope is the
  bump low-passed at 6 Hz: still the same shape); one returning each muscle the bump of the muscle half a
  cycle away gives r below 0 (bumps half a cycle apart do not overlap);
* with the real estimator (the CLI, end to end) the angles the model tracked are the reference cycle's, and
  summary.json / curves.csv / the printed lines carry the EMA-MMA figures.
* the recorded profile's MVC levels, stored by the session as JSON with ``emg.units``, normalise the EMG.
"""
import json
import tomllib
from types import SimpleNamespace

import numpy as np
import pytest

from alfs.analysis.kinetics import analyze_kinetics
from alfs.analysis.recording import load_any
from alfs.cli import main as alfs_main
from alfs.control.reference_cycle import default_cycle
from alfs.model.parameters import MUSCLE_NAMES
from alfs.recording.writer import SessionRecorder
from alfs.session.sink import session_layout
from alfs.sim.emg_amplifier import EmgSignalModel, SurfaceEmgGenerator
from alfs.sim.sensor import REPO_ROOT
from alfs.stim.profile import parse_profile

N_CYCLES = 12
EMG_HZ = 2000.0
FORCE_HZ = 80.0
BUMP_CENTRES_PCT = (10.0, 25.0, 40.0, 55.0, 70.0, 85.0)   # one per muscle, MUSCLE_NAMES order
BUMP_SD_PCT = 7.0
SETTINGS = {"format": "alfs-session", "tables": {"cycle": "default", "objective": "forces", "force_bound": "paper"},
            "sensor": {"rim_radius_m": 0.27}}


def bumps(phase_pct, centres=BUMP_CENTRES_PCT):
    """Activation per muscle (n, 6): a Gaussian bump on a 0.05 floor, periodic in phase."""
    ph = np.asarray(phase_pct, float)[:, None]
    d = (ph - np.asarray(centres)[None, :] + 50.0) % 100.0 - 50.0
    return 0.05 + 0.5 * np.exp(-0.5 * (d / BUMP_SD_PCT) ** 2)


def _profile_json_dict():
    d = tomllib.loads((REPO_ROOT / "profiles" / "sim_participant.toml").read_text())
    return parse_profile(d, "sim_participant.toml").to_dict()


def write_session_like(path, cycle, settings=SETTINGS):
    """Forces of `cycle` for N_CYCLES periods (both chips' rows, as the session writes forces/samples), EMG of
    the bumps at the same phase; the profile stored as the session stores it (JSON)."""
    period = cycle.period_s
    end = (N_CYCLES + 1) * period
    rec = SessionRecorder(path, session_layout(MUSCLE_NAMES, (), MUSCLE_NAMES), profile=_profile_json_dict(),
                          session_file="[sensor]\nrim_radius_m = 0.27\n",
                          attrs={"session_settings": json.dumps(settings), "reference_cycle": cycle.provenance}
                          if settings is not None else {},
                          threaded=False).open()
    t0 = 0.5 * period                      # force starts mid-cycle: the first onset is a real crossing
    for chip, rate in ((0, FORCE_HZ), (1, 93.4)):
        t = np.arange(0.0, end, 1.0 / rate)
        f = cycle.at(((t - t0) / period * 100.0) % 100.0)
        f_t = np.where(t >= t0, f["tangential_force_n"], 0.0)
        f_r = np.where(t >= t0, f["radial_force_n"], 0.0)
        rec.append_columns("forces/samples", t_host_s=t, chip=np.full(t.size, chip), seq=np.arange(t.size),
                           tangential_n=f_t, radial_n=f_r)
    gen = SurfaceEmgGenerator(EmgSignalModel(), len(MUSCLE_NAMES))
    block = 200
    for k in range(int(end * EMG_HZ) // block):
        te = (k * block + np.arange(block)) / EMG_HZ
        rec.emg_chunk(gen.generate(bumps(((te - t0) / period * 100.0) % 100.0)), te, te, te[-1] + 0.005, 0.0)
    rec.close()
    return path


@pytest.fixture(scope="module")
def cycle():
    return default_cycle()


@pytest.fixture(scope="module")
def recording(tmp_path_factory, cycle):
    return write_session_like(tmp_path_factory.mktemp("sm") / "session.h5", cycle)


class FakeEstimator:
    """Returns given activation curves; remembers what it was called with."""

    def __init__(self, centres):
        self.centres = centres
        self.calls = []

    def __call__(self, phase_pct, tangential_force_n, radial_force_n, joint_angles_rad=None, **kw):
        self.calls.append(dict(phase=np.asarray(phase_pct), ft=np.asarray(tangential_force_n),
                               fr=np.asarray(radial_force_n), angles=joint_angles_rad, **kw))
        n = len(phase_pct)
        return SimpleNamespace(phase_pct=np.asarray(phase_pct), activation=bumps(phase_pct, self.centres),
                               muscle_names=MUSCLE_NAMES, torque_nm=np.ones((n, 2)), reserve_torque_nm=np.zeros((n, 2)))


def _phase_of_detected_onset_pct(cycle):
    """Where in the reference cycle the detector's onset falls (the moment first above 1 N·m): the analysis's
    0 % is there, so the bumps are seen shifted by it."""
    ph = np.linspace(0, 100, 10001)[:-1]
    m = cycle.at(ph)["tangential_force_n"] * 0.27
    return float(ph[np.argmax(m > 1.0)])


def test_the_estimator_gets_the_reference_cycle_the_sessions_settings_and_the_mean_forces(recording, cycle):
    fake = FakeEstimator(BUMP_CENTRES_PCT)
    res = analyze_kinetics(load_any(recording), estimator=fake)
    (call,) = fake.calls
    assert call["angles"] is None                          # no joint kinematics recorded
    assert call["reference"].provenance == cycle.provenance
    assert call["objective"] == "forces" and call["force_bound"] == "paper"
    assert len(call["phase"]) == 100 and call["phase"][0] == 0.0 and call["phase"][-1] == 99.0
    # the reference cycle's forces, 7 Hz zero-phase low-passed: peaks within 3 % (the push's kinks are
    # rounded by the filter; the 80 Hz sampling of the peak loses < 0.1 %)
    assert np.max(call["ft"]) == pytest.approx(np.max(cycle.tangential_force_n), rel=0.03)
    assert res.model is not None and res.summary()["estimate"]["reference_cycle"] == cycle.provenance
    assert "reference cycle" in res.summary()["estimate"]["joint_angles"]


def test_ema_mma_of_matching_curves_is_high_and_of_curves_half_a_cycle_apart_is_negative(recording, cycle):
    k = load_any(recording)
    shift = _phase_of_detected_onset_pct(cycle)
    matching = tuple((c - shift) % 100.0 for c in BUMP_CENTRES_PCT)         # the bumps on the analysis's 0 %
    s = analyze_kinetics(k, estimator=FakeEstimator(matching)).summary()
    assert sorted(s["ema_vs_mma"]) == sorted(MUSCLE_NAMES)
    for m, v in s["ema_vs_mma"].items():
        assert v["r"] > 0.95, (m, v)                        # the 6 Hz envelope keeps a 7 %-wide bump's shape
    away = tuple(matching[(j + 3) % 6] for j in range(6))    # 45 % away: the bumps do not overlap
    s = analyze_kinetics(k, estimator=FakeEstimator(away)).summary()
    for m, v in s["ema_vs_mma"].items():
        assert v["r"] < 0.0, (m, v)
    assert set(s["correlations"]) == {"EMA-EMA", "EMA-MMA", "MMA-MMA"}


def test_no_model_leaves_it_out(recording):
    s = analyze_kinetics(load_any(recording), estimator=None).summary()
    assert s["estimate"] is None and s["correlations"] == {} and "--no-model" in s["model_step"]


def test_a_recording_without_a_session_gets_no_model_step(tmp_path, cycle):
    """`alfs stream --record` writes no session settings: no controller ran, no reference cycle to use."""
    k = load_any(write_session_like(tmp_path / "stream.h5", cycle, settings=None))
    fake = FakeEstimator(BUMP_CENTRES_PCT)
    s = analyze_kinetics(k, estimator=fake).summary()
    assert not fake.calls and s["estimate"] is None and "alfs stream" in s["model_step"]


def test_the_profiles_mvc_levels_as_the_session_stores_them_normalise_the_emg(recording):
    k = load_any(recording)
    prof = _profile_json_dict()
    units_v = {"mV": 1e-3}[prof["emg"]["units"]]
    expected = {c["muscle"]: c["mvc"] * units_v for c in prof["emg"]["channel"]}
    assert k.emg_mvc_v == pytest.approx(expected)
    assert analyze_kinetics(k).emg_normalisation == "MVC levels of the recorded profile"


def test_cli_runs_the_real_model_step_on_the_reference_angles(recording, cycle, tmp_path, capsys):
    out = tmp_path / "out"
    assert alfs_main(["analyze", str(recording), "-o", str(out)]) == 0
    printed = capsys.readouterr().out
    s = json.loads((out / "summary.json").read_text())
    assert "reference cycle" in s["estimate"]["joint_angles"] and "no joint kinematics" in s["estimate"]["joint_angles"]
    assert s["estimate"]["objective"] == "forces"
    for m in MUSCLE_NAMES:
        v = s["ema_vs_mma"][m]
        assert v["r"] is None or -1.0 <= v["r"] <= 1.0
        assert f"EMA-MMA {m}:" in printed
    assert sum(v["r"] is not None for v in s["ema_vs_mma"].values()) >= 4
    assert "reference cycle" in printed
    header = (out / "curves.csv").read_text().splitlines()[0].split(",")
    assert all(f"ema_{m}" in header for m in MUSCLE_NAMES)
    res = analyze_kinetics(load_any(recording), estimator="auto")
    est = res.model.estimate
    np.testing.assert_allclose(est.reference_joint_angles_rad, cycle.at(est.phase_pct)["joint_angles_rad"],
                               atol=1e-9)
