"""Force stage: counts -> N, causal low-pass, moment; chip join and flags."""
import math

import numpy as np
import pytest
from scipy import signal

from alfs.errors import ConfigError
from alfs.protocol.constants import FLAG_CONSTANT, FLAG_DOUT_STUCK_LOW, FLAG_RATE_10SPS
from alfs.session.forces import FLAG_SATURATED, FLAG_SETTLING, FLAG_TIMEOUT, ForceStage, filter_delay_s

from session_helpers import GAINS, OFFSETS, counts_for, linear_record


def test_constant_load_gives_its_force_and_moment_from_the_first_tick(record):
    fs = ForceStage(record, 80.0, 7.0, 0.27)
    ct, cr = counts_for(30.0, -12.0, record)
    assert fs.step(1, cr, 0, 0.0) is None                 # radial first: no tick yet
    for k in range(20):
        fs.step(1, cr, 0, k / 80 - 0.005)
        tick = fs.step(0, ct, 0, k / 80)
        # steady-state start: a constant input is constant from the first sample
        assert tick.tangential_n == pytest.approx(30.0, abs=2e-4)
        assert tick.radial_n == pytest.approx(-12.0, abs=2e-4)
        assert tick.moment_nm == pytest.approx(30.0 * 0.27, abs=1e-4)
        assert tick.radial_age_s == pytest.approx(0.005)       # the held radial sample is 5 ms old


def test_filter_matches_scipys_lfilter_of_the_same_butterworth(record):
    # independent second implementation: transfer-function form, lfilter, with the steady initial state
    fs_hz = 93.4
    rng = np.random.default_rng(1)
    force = 20.0 + np.cumsum(rng.normal(0, 2.0, 300))
    stage = ForceStage(record, fs_hz, 7.0, 0.27)
    ct = [counts_for(f, 5.0, record)[0] for f in force]
    cr = counts_for(0.0, 5.0, record)[1]
    stage.step(1, cr, 0, 0.0)
    got = np.array([stage.step(0, c, 0, k / fs_hz).tangential_n for k, c in enumerate(ct)])
    exact_in = np.array([record.counts_to_force_n(c, cr)[0] for c in ct])
    b, a = signal.butter(4, 7.0, fs=fs_hz)
    zi = signal.lfilter_zi(b, a) * exact_in[0]
    ref, _ = signal.lfilter(b, a, exact_in, zi=zi)
    assert np.max(np.abs(got - ref)) < 1e-6


def test_radial_is_held_and_its_age_reported(record):
    st = ForceStage(record, 80.0, 7.0, 0.27)
    st.step(1, counts_for(0, 10.0, record)[1], 0, 1.000)
    t1 = st.step(0, counts_for(5.0, 0, record)[0], 0, 1.004)
    assert t1.radial_age_s == pytest.approx(0.004)
    t2 = st.step(0, counts_for(5.0, 0, record)[0], 0, 1.0165)
    assert t2.radial_age_s == pytest.approx(0.0165)
    assert t2.radial_raw_n == pytest.approx(10.0, abs=1e-3)


def test_crosstalk_removed_with_both_counts():
    rec = linear_record(crosstalk=((1.0, 0.015), (-0.012, 1.0)))
    st = ForceStage(rec, 80.0, 7.0, 0.27)
    ct, cr = counts_for(40.0, 25.0, rec)
    st.step(1, cr, 0, 0.0)
    t = st.step(0, ct, 0, 0.01)
    assert t.tangential_raw_n == pytest.approx(40.0, abs=1e-3) and t.radial_raw_n == pytest.approx(25.0, abs=1e-3)


def test_flags(record):
    st = ForceStage(record, 80.0, 7.0, 0.27)
    ct, cr = counts_for(10.0, 0.0, record)
    st.step(1, cr, 0, 0.0)
    st.step(0, ct, 0, 0.0)
    # SETTLING: the value is not used (the previous count is held)
    t = st.step(0, ct + 100000, FLAG_SETTLING, 0.0125)
    assert t.tangential_raw_n == pytest.approx(10.0, abs=1e-3) and st.settling_skipped[0] == 1
    # TIMEOUT and SATURATED: a fault naming the chip, on either chip
    t = st.step(1, 0, FLAG_TIMEOUT, 0.02)
    assert "radial (chip 1)" in t.fault and "TIMEOUT" in t.fault and math.isnan(t.tangential_n)
    assert t.fault_kind == "stale_force"              # no conversion came: the force is stale
    t = st.step(0, 8388607, FLAG_SATURATED, 0.025)
    assert "tangential (chip 0)" in t.fault and "saturated" in t.fault
    assert t.fault_kind == "force_invalid"            # a value came, but it is no measurement
    # protocol v2 chip conditions that make the value meaningless
    for flag, word in ((FLAG_DOUT_STUCK_LOW, "DOUT stuck low"), (FLAG_CONSTANT, "same value"),
                       (FLAG_RATE_10SPS, "10 SPS")):
        t = st.step(1, cr, flag, 0.03)
        assert "radial (chip 1)" in t.fault and word in t.fault and t.fault_kind == "force_invalid"


def test_rate_must_carry_the_cutoff(record):
    with pytest.raises(ConfigError, match="twice the cutoff"):
        ForceStage(record, 10.0, 7.0)


def test_filter_delay_by_hand():
    # group delay at DC of an analog filter with poles p_k on the unit circle (times w_c): sum(-Re p_k) / w_c;
    # 4th-order Butterworth poles at angles 5pi/8, 7pi/8 (+ conjugates): 2 (sin(pi/8) + sin(3pi/8)) = 2.6131
    tau_analog = 2 * (np.sin(np.pi / 8) + np.sin(3 * np.pi / 8)) / (2 * np.pi * 7.0)
    # the bilinear transform warps 7 Hz at 80 Hz slightly; the digital delay is within 5 % of the analog one
    assert filter_delay_s(80.0, 7.0) == pytest.approx(tau_analog, rel=0.05)


def test_sos_step_is_scipys_sosfilt_sample_by_sample():
    from alfs.session.forces import SosStep
    sos = signal.butter(4, 7.0, fs=93.4, output="sos")
    rng = np.random.default_rng(4)
    x = 10.0 + np.cumsum(rng.normal(0, 1, (500, 2)), axis=0)
    zi = signal.sosfilt_zi(sos)[:, :, None] * x[0][None, None, :]
    ref, _ = signal.sosfilt(sos, x, axis=0, zi=zi)
    st = SosStep(sos, 2)
    got = np.array([st.step(row) for row in x])
    assert np.max(np.abs(got - ref)) < 1e-12


def test_linear_conversion_is_the_records_arithmetic():
    from alfs.calibration.record import CalibrationRecord
    from alfs.session.forces import LinearConversion
    from alfs.sim.sensor import REPO_ROOT
    rec = CalibrationRecord.load(REPO_ROOT / "calibration" / "records" / "sim-default_example.json")
    conv = LinearConversion(rec)
    rng = np.random.default_rng(0)
    for t, r in rng.integers(-8_000_000, 8_000_000, (200, 2)):
        assert conv.counts_to_force_n(int(t), int(r)) == rec.counts_to_force_n(int(t), int(r))
