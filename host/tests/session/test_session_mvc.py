"""The MVC step's refusals (stale, flat) and its level on synthetic EMG whose envelope level is known."""
import numpy as np
import pytest

from alfs.errors import ConfigError
from alfs.session.mvc import _level

FS = 2000.0


def _chunks(x, t, n=20):
    return [(x[i:i + n], t[i:i + n]) for i in range(0, len(x), n)]


def test_a_flat_channel_is_refused_with_what_to_do():
    t = np.arange(int(2 * FS)) / FS
    x = np.random.default_rng(1).normal(0, 1e-4, (len(t), 6))
    x[:, 2] = 3e-7                                      # electrode off: a constant
    with pytest.raises(ConfigError, match=r"MVC step for PM \(EMG channel 3\): the channel was flat.*electrode"):
        _level("PM", 2, _chunks(x, t), FS, 6, 2.0, 0.5, 1e-6, 0.25)


def test_stale_emg_is_refused_too_few_samples_or_a_gap():
    t = np.arange(int(2 * FS)) / FS
    x = np.random.default_rng(2).normal(0, 1e-4, (len(t), 6))
    with pytest.raises(ConfigError, match="the EMG was stale: 2000 samples arrived in 2 s"):
        _level("AD", 0, _chunks(x[:2000], t[:2000]), FS, 6, 2.0, 0.5, 1e-6, 0.25)
    keep = (t < 0.8) | (t > 1.1)                        # a 300 ms hole, enough samples otherwise
    x2 = np.vstack([x, x[:1000]])
    t2 = np.concatenate([t, 2.0 + np.arange(1000) / FS])
    k2 = np.concatenate([keep, np.ones(1000, bool)])
    with pytest.raises(ConfigError, match=r"no sample for 30\d ms during the step"):
        _level("AD", 0, _chunks(x2[k2], t2[k2]), FS, 6, 2.0, 0.5, 1e-6, 0.25)


def test_the_level_of_a_sine_is_its_rectified_mean():
    """A 100 Hz sine of amplitude A (inside the band): the causal chain's envelope settles at the rectified
    mean 2A/pi; the best 0.5 s mean of a 3 s step is that within the 6 Hz envelope's ripple (< 1 %)."""
    t = np.arange(int(3 * FS)) / FS
    a = 2e-4
    x = np.zeros((len(t), 6))
    x[:, 1] = a * np.sin(2 * np.pi * 100 * t)
    x[:, [0, 2, 3, 4, 5]] = np.random.default_rng(3).normal(0, 1e-6, (len(t), 5))
    level, info = _level("PD", 1, _chunks(x, t), FS, 6, 3.0, 0.5, 1e-6, 0.25)
    assert level == pytest.approx(2 * a / np.pi, rel=0.01)
    assert info["samples"] == len(t)
