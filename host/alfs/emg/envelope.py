"""The online EMG envelope of the live session, normalised by MVC levels.

The chain is alfs.signals' (paper section 2.5: band-pass 10-500 Hz, full-wave rectification, 6 Hz low-pass,
Butterworth, run causally with :class:`alfs.signals.filters.CausalFilter`; see
:class:`alfs.signals.emg.OnlineEmgChain`), with one addition for stimulation: samples inside artefact
windows (:mod:`alfs.emg.artefact`) are held before the band-pass and left out of the low-pass. Left out,
not zeroed: the rectified signal with the blanked samples set to 0 is low-passed, and so is the indicator of
the kept samples; their ratio is the low-pass of the kept samples only ("normalized convolution", Knutsson &
Westin 1993, Proc. IEEE CVPR 515-523). Without pulses the output is exactly OnlineEmgChain's (tested).

Normalisation: each channel divided by its MVC level (volts of envelope at a maximal voluntary contraction),
from the profile or from an MVC step (:func:`mvc_levels_from_step`): 1 = MVC.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import signal

from alfs.emg.artefact import ArtefactBlanker
from alfs.errors import ConfigError
from alfs.signals.emg import EmgChainConfig
from alfs.signals.filters import CausalFilter

#: Below this share of kept samples in the envelope filter's memory the blanked-sample correction is not
#: applied beyond it (1 / 0.2 = 5x at most): a stream blanked more than 80 % carries too little EMG.
MIN_KEPT_FRACTION = 0.2


@dataclass(frozen=True)
class EnvelopeBlock:
    """One block of envelopes.

    Attributes
    ----------
    envelope_v : ndarray (n, channels)
        Linear envelope, volts.
    envelope_mvc : ndarray (n, channels) or None
        Envelope / MVC level (1 = MVC); None without MVC levels.
    blanked : ndarray (n,) of bool
        Samples inside an artefact window.
    kept_fraction : ndarray (n,)
        Low-passed share of kept samples (1 without blanking).
    """

    envelope_v: np.ndarray
    envelope_mvc: np.ndarray | None
    blanked: np.ndarray
    kept_fraction: np.ndarray


class EmgEnvelope:
    """Causal envelope per channel with artefact blanking and MVC normalisation.

    Parameters
    ----------
    rate_hz : float
    n_channels : int
    mvc_v : sequence of float, optional
        MVC level of each channel, volts of envelope (from the profile or :func:`mvc_levels_from_step`).
    config : EmgChainConfig
        Band and envelope cutoff (defaults: the paper's).
    blank_window_s, blank_pre_s : float
        Artefact window after / before each pulse (see :class:`alfs.emg.artefact.ArtefactBlanker`).
    """

    def __init__(self, rate_hz: float, n_channels: int, mvc_v=None, config: EmgChainConfig = EmgChainConfig(),
                 blank_window_s: float = 0.02, blank_pre_s: float = 0.001):
        self.rate_hz = float(rate_hz)
        self.n_channels = int(n_channels)
        self.config = config
        self._band = CausalFilter(config.band_spec().design(rate_hz, "online EMG band-pass"), n_channels, "zero")
        env_sos = config.envelope_spec().design(rate_hz, "online EMG envelope")
        self._env = CausalFilter(env_sos, n_channels, "zero")
        self._kept = CausalFilter(env_sos, 1, "first")
        self._kept_rest = signal.sosfilt_zi(env_sos)[:, :, None]   # its state at rest on 1 (nothing blanked)
        self._kept_resting = False      # the filter is at that rest: its output is 1, it need not run
        self.blanker = ArtefactBlanker(n_channels, blank_window_s, blank_pre_s)
        self.mvc_v = None
        if mvc_v is not None:
            self.set_mvc(mvc_v)

    def set_mvc(self, mvc_v) -> None:
        """Set the MVC levels (volts), one positive value per channel."""
        level = np.asarray(mvc_v, dtype=float).reshape(-1)
        if level.shape != (self.n_channels,) or not np.all(np.isfinite(level)) or np.any(level <= 0):
            raise ConfigError(f"EMG envelope: MVC levels must be {self.n_channels} positive volts, got {mvc_v!r}")
        self.mvc_v = level

    def reset(self) -> None:
        self._band.reset()
        self._env.reset()
        self._kept.reset()
        self._kept_resting = False

    def process(self, samples_v, t_host_s=None, pulse_times_s=()) -> EnvelopeBlock:
        """Envelope of one block.

        Parameters
        ----------
        samples_v : ndarray (n, channels)
            Raw EMG, volts.
        t_host_s : ndarray (n,), optional
            Sample times (needed with pulses).
        pulse_times_s : sequence of float
            Expected stimulation pulses near this block (host clock).
        """
        x = np.asarray(samples_v, dtype=float)
        if x.ndim != 2 or x.shape[1] != self.n_channels:
            raise ConfigError(f"EMG envelope: block of shape {x.shape}, expected (n, {self.n_channels})")
        if not np.all(np.isfinite(x)):
            raise ConfigError("EMG envelope: block contains NaN or infinite samples; filter state left unchanged")
        n = x.shape[0]
        if len(pulse_times_s):
            if t_host_s is None:
                raise ConfigError("EMG envelope: sample times are needed to blank stimulation pulses")
            b = self.blanker.process(x, t_host_s, pulse_times_s)
            x, mask = b.samples_v, b.mask
        else:
            mask = np.zeros(n, dtype=bool)
            if n:
                self.blanker._hold = x[-1].copy()
        rect = np.abs(self._band.process(x))
        blanked = bool(mask.any())
        if blanked:
            rect = rect * (~mask)[:, None]
        env = self._env.process(rect)
        if not blanked and self._kept_resting:
            # Nothing blanked now nor still in the kept-fraction filter's memory: its input is 1 and its state
            # is the rest state on 1, so its output is 1 (the correction below would divide by 1). Skipping it
            # saves a third of the envelope's filter calls while no stimulation runs.
            frac = np.ones(n)
        else:
            frac = self._kept_fraction(mask)
            if blanked or np.any(frac < 1.0 - 1e-12):
                env = env / np.maximum(frac, MIN_KEPT_FRACTION)[:, None]
        norm = env / self.mvc_v if self.mvc_v is not None else None
        return EnvelopeBlock(env, norm, mask, frac)


    def _kept_fraction(self, mask) -> np.ndarray:
        """Low-pass of the indicator of kept samples; notes when the filter is back at rest on 1."""
        kept = self._kept
        frac = kept.process((~mask).astype(float)[:, None])[:, 0]
        if not mask.any() and np.max(np.abs(kept._zi - self._kept_rest)) < 1e-13:
            kept._zi = self._kept_rest.copy()   # settled: the rest state exactly, so skipping changes nothing
            self._kept_resting = True
        else:
            self._kept_resting = False
        return frac


def mvc_levels_from_step(envelope_v, rate_hz: float, window_s: float = 0.5, what: str = "MVC step") -> np.ndarray:
    """MVC level of each channel: the highest mean of the envelope over ``window_s`` during the MVC step.

    Averaging over a window of about 500 ms around the peak, rather than taking the single highest sample,
    is the usual practice for MVC normalisation (Konrad 2005, The ABC of EMG, Noraxon).

    Parameters
    ----------
    envelope_v : ndarray (n, channels)
        Envelope recorded while the person contracted maximally, volts.

    Raises
    ------
    ConfigError
        Too short a step, or a channel without activity.
    """
    e = np.asarray(envelope_v, dtype=float)
    if e.ndim != 2:
        raise ConfigError(f"{what}: envelope of shape {e.shape}, expected (n_samples, n_channels)")
    w = max(1, int(round(window_s * rate_hz)))
    if e.shape[0] < w:
        raise ConfigError(f"{what}: {e.shape[0] / rate_hz:.2f} s recorded, at least {window_s:g} s needed")
    c = np.cumsum(np.vstack([np.zeros((1, e.shape[1])), e]), axis=0)
    means = (c[w:] - c[:-w]) / w
    level = means.max(axis=0)
    bad = [i for i, v in enumerate(level) if not v > 0]
    if bad:
        raise ConfigError(f"{what}: channel(s) {bad} show no activity; check the electrodes and repeat the step")
    return level
