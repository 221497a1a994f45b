"""The pure EMG stages against hand-made references: blanking of known artefacts, pulse times, the envelope
(equal to alfs.signals' OnlineEmgChain without pulses; the clean signal's envelope with them), MVC levels,
dejitter of a stream with known true times, and the health conditions under injected time."""
import numpy as np
import pytest
from scipy import signal

from alfs.emg.artefact import ArtefactBlanker, PulseSchedule, blank_mask, pulse_train_s
from alfs.emg.clock import Dejitter
from alfs.emg.envelope import EmgEnvelope, mvc_levels_from_step
from alfs.emg.health import EmgHealthMonitor
from alfs.emg.units import volts_per_unit
from alfs.errors import ConfigError, EmgStreamError
from alfs.signals.emg import OnlineEmgChain

FS = 2000.0


def test_pulse_train_by_hand():
    np.testing.assert_allclose(pulse_train_s(1.0, 1.2, 25.0, 0.0, 10.0), [1.0, 1.04, 1.08, 1.12, 1.16])
    np.testing.assert_allclose(pulse_train_s(1.0, None, 25.0, 1.05, 1.13), [1.08, 1.12])
    assert pulse_train_s(1.0, 1.2, 25.0, 2.0, 3.0).size == 0
    sched = PulseSchedule(50.0, latency_s=0.005)
    sched.command(1.0, True)
    sched.command(1.01, True)                 # still on: the same train
    sched.command(1.1, False)
    sched.command(2.0, True)
    np.testing.assert_allclose(sched.pulses(0.0, 2.05), [1.005, 1.025, 1.045, 1.065, 1.085, 2.005, 2.025, 2.045])
    with pytest.raises(ConfigError, match="frequency"):
        PulseSchedule(0.0)


def _expected_blanking(x, t, pulses, pre, window, hold0):
    """Sample by sample, as a person would do it: inside a window, repeat the last sample before it."""
    out = x.copy()
    last = hold0.copy()
    for i in range(len(t)):
        inside = any(p - pre <= t[i] < p + window for p in pulses)
        if inside:
            out[i] = last
        else:
            last = x[i].copy()
    return out


def test_blanking_removes_known_artefacts_and_leaves_every_other_sample_untouched():
    t = np.arange(int(0.5 * FS)) / FS
    clean = np.column_stack([50e-6 * np.sin(2 * np.pi * 80 * t), 30e-6 * np.cos(2 * np.pi * 55 * t)])
    pulses = pulse_train_s(0.0123, None, 30.0, 0.0, 0.5)
    art = np.zeros_like(t)
    for p in pulses:                      # 5 mV spike decaying with 2 ms time constant, gone within 12 ms
        k = (t >= p) & (t < p + 0.012)
        art[k] += 5e-3 * np.exp(-(t[k] - p) / 0.002)
    x = clean + art[:, None]
    b = ArtefactBlanker(2, window_s=0.015, pre_s=0.001)
    out = b.process(x, t, pulses)
    expected = _expected_blanking(x, t, pulses, 0.001, 0.015, np.zeros(2))
    np.testing.assert_array_equal(out.samples_v, expected)
    np.testing.assert_array_equal(out.samples_v[~out.mask], clean[~out.mask])     # outside: the clean signal
    assert np.abs(out.samples_v).max() <= 50e-6 + 1e-12                          # no artefact left
    assert out.mask.sum() == pytest.approx(len(pulses) * 0.016 * FS, abs=len(pulses))


def test_blanking_is_the_same_whatever_the_block_boundaries():
    rng = np.random.default_rng(3)
    t = np.arange(3000) / FS
    x = rng.standard_normal((3000, 3))
    pulses = pulse_train_s(0.001, None, 40.0, 0.0, 1.5)
    whole = ArtefactBlanker(3, 0.01, 0.0005).process(x, t, pulses).samples_v
    b = ArtefactBlanker(3, 0.01, 0.0005)
    cuts = np.sort(rng.choice(np.arange(1, 3000), 40, replace=False))
    parts = [b.process(x[a:c], t[a:c], pulses).samples_v for a, c in zip(np.r_[0, cuts], np.r_[cuts, 3000])]
    np.testing.assert_array_equal(np.vstack(parts), whole)


def test_blank_mask_edges():
    t = np.array([0.0, 0.00905, 0.0099, 0.01, 0.0199, 0.0201, 0.0301])
    np.testing.assert_array_equal(blank_mask(t, [0.01], 0.001, 0.01), [False, True, True, True, True, False, False])
    assert not blank_mask(t, [], 0.001, 0.01).any()


def _noise_emg(n, rms, seed=1):
    from scipy import signal
    rng = np.random.default_rng(seed)
    sos = signal.butter(4, (20, 400), "bandpass", fs=FS, output="sos")
    y = signal.sosfilt(sos, rng.standard_normal((n + 2000, 2)), axis=0)[2000:]
    return rms * y / y.std(axis=0)


def test_without_pulses_the_envelope_is_alfs_signals_online_chain():
    x = _noise_emg(6000, 100e-6)
    ref = OnlineEmgChain(FS, 2).process(x)
    env = EmgEnvelope(FS, 2, mvc_v=[2e-4, 1e-4])
    got = np.vstack([env.process(x[i:i + 37]).envelope_v for i in range(0, 6000, 37)])
    np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-18)
    blk = EmgEnvelope(FS, 2, mvc_v=[2e-4, 1e-4]).process(x)
    np.testing.assert_allclose(blk.envelope_mvc, ref / [2e-4, 1e-4], rtol=1e-12)


def test_with_artefacts_the_blanked_envelope_is_the_clean_one_the_raw_one_is_not():
    n = int(4 * FS)
    t = np.arange(n) / FS
    clean = _noise_emg(n, 100e-6)
    pulses = pulse_train_s(0.003, None, 25.0, 0.0, 4.0)
    art = np.zeros(n)
    for p in pulses:
        k = (t >= p) & (t < p + 0.01)
        art[k] += 3e-3 * np.exp(-(t[k] - p) / 0.002) * np.sign(np.sin(2 * np.pi * 500 * (t[k] - p)) + 1e-9)
    x = clean + art[:, None]
    ref = OnlineEmgChain(FS, 2).process(clean)[int(FS):]          # after the filters settled
    raw = OnlineEmgChain(FS, 2).process(x)[int(FS):]
    blanked = EmgEnvelope(FS, 2, blank_window_s=0.015, blank_pre_s=0.001).process(x, t, pulses).envelope_v[int(FS):]
    err_raw = np.median(np.abs(raw / ref - 1))
    err_blank = np.median(np.abs(blanked / ref - 1))
    assert err_raw > 1.0                     # the artefacts dominate the raw envelope
    assert err_blank < 0.15, err_blank       # blanked (37 % of samples) and compensated: the clean level


def test_stimulation_on_off_on_in_blocks_is_the_normalized_convolution_of_the_whole_signal():
    """Blocks with and without pulses (the envelope skips its kept-fraction filter while nothing is blanked):
    the output equals the normalized convolution written out with scipy on the whole signal at once."""
    n = int(6 * FS)
    t = np.arange(n) / FS
    x = _noise_emg(n, 100e-6)
    trains = [pulse_train_s(1.003, 2.0, 30.0, 0.0, 6.0), pulse_train_s(3.5, 4.2, 30.0, 0.0, 6.0)]
    pulses = np.concatenate(trains)
    art = np.zeros(n)
    for p in pulses:
        k = (t >= p) & (t < p + 0.008)
        art[k] += 2e-3 * np.exp(-(t[k] - p) / 0.002)
    x = x + art[:, None]
    env = EmgEnvelope(FS, 2, blank_window_s=0.012, blank_pre_s=0.001)
    got = []
    for i in range(0, n, 200):                 # the session's 100 ms batches
        tb = t[i:i + 200]
        near = pulses[(pulses > tb[0] - 0.05) & (pulses < tb[-1] + 0.01)]
        got.append(env.process(x[i:i + 200], tb, near).envelope_v)
    got = np.vstack(got)
    # reference: hold, band-pass, rectify, zero the blanked, low-pass both, divide (docs/emg.md)
    mask = blank_mask(t, pulses, 0.001, 0.012)
    held = x.copy()
    for i in np.flatnonzero(mask):
        held[i] = held[i - 1]
    from alfs.signals.emg import EmgChainConfig
    cfg = EmgChainConfig()
    band = cfg.band_spec().design(FS, "band")
    low = cfg.envelope_spec().design(FS, "env")
    keep = (~mask).astype(float)
    rect = np.abs(signal.sosfilt(band, held, axis=0)) * keep[:, None]
    num = signal.sosfilt(low, rect, axis=0)
    den = signal.sosfilt(low, keep, zi=signal.sosfilt_zi(low) * keep[0])[0]
    ref = num / np.maximum(den, 0.2)[:, None]
    np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-15)
    assert mask[int(1.5 * FS):int(1.6 * FS)].any() and not mask[int(2.5 * FS):int(3.4 * FS)].any()


def test_mvc_levels_from_a_step_by_hand():
    e = np.zeros((3000, 2))
    e[1000:2000, 0] = 2.0                     # 0.5 s at 2.0 V: the 0.5 s window mean is 2.0
    e[500:700, 1] = 4.0                       # 0.1 s at 4.0 in a 0.5 s window: 0.8
    np.testing.assert_allclose(mvc_levels_from_step(e, 2000.0, 0.5), [2.0, 0.8])
    e[:, 1] = 0
    with pytest.raises(ConfigError, match=r"channel\(s\) \[1\] show no activity"):
        mvc_levels_from_step(e, 2000.0)
    with pytest.raises(ConfigError, match="at least 0.5 s"):
        mvc_levels_from_step(np.ones((100, 2)), 2000.0)


def test_dejitter_recovers_the_true_sample_times_of_a_drifting_jittery_stream():
    rng = np.random.default_rng(7)
    true_rate = FS * (1 + 40e-6)             # the amplifier's crystal 40 ppm fast
    dj = Dejitter(FS, halftime_s=90.0)
    errs, raw_errs = [], []
    n0 = 0
    for k in range(3000):                    # 30 s in chunks of 20 samples stamped on arrival
        n = 20
        true_t = 1000.0 + (n0 + np.arange(n)) / true_rate
        stamp = true_t + rng.uniform(0, 0.004)          # each chunk late by 0-4 ms, all its samples alike
        got, disc = dj.process(stamp)
        assert disc is None
        if k > 500:
            errs.append(got - true_t)
            raw_errs.append(stamp - true_t)
        n0 += n
    errs = np.concatenate(errs)
    raw = np.concatenate(raw_errs)
    # the jitter's mean (2 ms) is a constant delay no dejitter can see; its spread is what goes
    assert np.std(errs) < 0.1 * np.std(raw), (np.std(errs), np.std(raw))
    assert abs(np.mean(errs) - 0.002) < 0.0005
    assert dj.rate_estimate_hz == pytest.approx(true_rate, rel=5e-6)


def test_dejitter_restarts_on_a_jump_and_says_where():
    dj = Dejitter(FS)
    dj.process(10.0 + np.arange(100) / FS)
    t, disc = dj.process(12.0 + (100 + np.arange(100)) / FS)
    assert disc is not None and disc.sample_index == 100 and disc.step_s == pytest.approx(2.0)
    np.testing.assert_allclose(t, 12.0 + (100 + np.arange(100)) / FS, atol=1e-9)
    with pytest.raises(ConfigError, match="irregular-rate"):
        Dejitter(0.0)


def test_health_conditions_under_injected_time():
    names = ("AD", "PD")
    m = EmgHealthMonitor(2, FS, names, "EMG stream 'x'", stale_after_s=0.2, flat_window_s=0.25, flat_rms_v=1e-7)
    m.start(0.0)
    rng = np.random.default_rng(1)
    t = 0.0
    conds = []
    for k in range(60):                      # 0.6 s of data in 10 ms chunks, arriving 5 ms late
        ts = t + np.arange(20) / FS
        x = 1e-5 * rng.standard_normal((20, 2))
        if k >= 30:
            x[:, 1] = 3e-6                   # PD constant from 0.3 s: flat after a 0.25 s window
        conds += m.feed(x, ts, ts[-1] + 0.005)
        t += 0.01
    flat = [c for c in conds if c.kind == "flat"]
    assert len(flat) == 1 and flat[0].active and flat[0].channel == 1 and "PD is flat" in flat[0].message
    assert 0.54 <= flat[0].t_host_s <= 0.56
    assert m.check(0.7) == [] and m.health(0.7).flat_channels == (1,)
    (stale,) = m.check(0.81)                 # last arrival 0.6045
    assert stale.kind == "stale" and stale.active and "no EMG for 205 ms" in stale.message
    assert m.health(0.81).stale and not m.health(0.81).ok
    assert m.check(0.9) == []                # reported once
    # data again, but stamped 2 s in the future: a clock jump
    ts = 2.9 + np.arange(20) / FS
    c = m.feed(1e-5 * rng.standard_normal((20, 2)), ts, 0.91)
    kinds = [(x.kind, x.active) for x in c]
    assert kinds == [("stale", False), ("clock_jump", True), ("flat", False)]     # PD has a signal again
    ts = 0.92 + np.arange(20) / FS
    c = m.feed(1e-5 * rng.standard_normal((20, 2)), ts, ts[-1] + 0.003)
    assert [(x.kind, x.active) for x in c] == [("clock_jump", False)]


def test_health_reports_a_pause_as_a_gap():
    m = EmgHealthMonitor(1, FS, stale_after_s=0.2)
    m.feed(np.ones((20, 1)), np.arange(20) / FS, 0.0105)
    from alfs.emg.clock import Discontinuity
    ts = 1.0 + np.arange(20) / FS                  # 1 s later, arriving 1 s later: a pause
    c = m.feed(np.ones((20, 1)), ts, ts[-1] + 0.001, Discontinuity(20, 0.99))
    gap = [x for x in c if x.kind == "gap"]
    assert gap and "about 1980 samples" in gap[0].message


def test_units():
    assert volts_per_unit("microvolts", "x") == 1e-6 and volts_per_unit("uV", "x") == 1e-6
    assert volts_per_unit("mV", "x") == 1e-3 and volts_per_unit("V", "x") == 1.0
    with pytest.raises(EmgStreamError, match="stream 'e', AD: unit 'mA' is not a voltage"):
        volts_per_unit("mA", "stream 'e', AD")
    with pytest.raises(EmgStreamError, match="no unit declared"):
        volts_per_unit("", "stream 'e', AD")
