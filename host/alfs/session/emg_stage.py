"""EMG stage: raw EMG chunks -> envelopes -> voluntary activation per muscle, with flat detection and
stimulation-artefact blanking.

Per chunk (2 kHz samples of the amplifier's channels, LSL timestamps mapped to host time):

1. the envelope of `alfs.emg.envelope.EmgEnvelope` (the paper's chain run causally: 10-500 Hz band-pass,
   full-wave rectification, 6 Hz low-pass, state carried across chunks so the result does not depend on how
   the stream is cut), with its stimulation-artefact blanking: samples within `blanking_s` after an expected
   pulse (1 ms before it too) are held and left out of the low-pass. The pulse times come from the
   stimulation schedule (`PulseTrain`: the first acknowledged non-zero update and the profile's frequency),
   as known when the chunk is processed (recorded, so replay blanks the same samples);
2. normalisation by each channel's MVC level (envelope volts at MVC, from the profile or an MVC step),
   voluntary activation = normalised envelope clipped to [0, 1];
3. flat detection: a channel whose raw peak-to-peak over the last `flat_window_s` is below
   `flat_threshold_v` is flat (electrode off, lead broken, channel dead). Until a whole window has been
   seen, every channel is "not ready".

The force tick reads the latest state (zero-order hold of the 2 kHz envelope at the 80-95 Hz tick).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from alfs.emg.artefact import pulse_train_s
from alfs.emg.envelope import EmgEnvelope
from alfs.errors import ConfigError
from alfs.signals.emg import EmgChainConfig

#: Blanking starts this long before each expected pulse (the device's pulse clock is not seen by the host).
BLANK_PRE_S = 0.001


@dataclass(frozen=True, slots=True)
class PulseTrain:
    """Stimulation pulses at `t0_s + k / frequency_hz` (host time), k >= 0; t0 NaN = no stimulation."""

    t0_s: float
    frequency_hz: float

    @property
    def active(self) -> bool:
        return not math.isnan(self.t0_s) and self.frequency_hz > 0

    def pulses(self, t0_s: float, t1_s: float) -> np.ndarray:
        """Pulse times in [t0_s, t1_s)."""
        if not self.active:
            return np.empty(0)
        return pulse_train_s(self.t0_s, None, self.frequency_hz, t0_s, t1_s)

    def blanked(self, t_s: np.ndarray, window_s: float) -> np.ndarray:
        """Mask of the sample times that fall within `window_s` after a pulse (or BLANK_PRE_S before it)."""
        from alfs.emg.artefact import blank_mask
        t = np.asarray(t_s, float)
        if not self.active or window_s <= 0 or t.size == 0:
            return np.zeros(t.shape, bool)
        return blank_mask(t, self.pulses(t[0] - window_s - 1.0 / self.frequency_hz, t[-1] + BLANK_PRE_S + 1e-9),
                          BLANK_PRE_S, window_s)


NO_PULSES = PulseTrain(float("nan"), 0.0)


@dataclass(frozen=True)
class EmgState:
    """What the force tick reads.

    Attributes
    ----------
    envelope_v : ndarray (n_channels,)
        Latest envelope per channel, V.
    activation : ndarray (n_channels,)
        Normalised envelope clipped to [0, 1].
    envelope_mvc : ndarray (n_channels,)
        Envelope / MVC level, not clipped (1 = MVC).
    flat : ndarray of bool (n_channels,)
    ready : bool
        A whole flat-detection window has been seen.
    t_last_sample_s : float
        Host time of the newest sample processed (NaN before any).
    samples : int
        Samples processed so far.
    """

    envelope_v: np.ndarray
    activation: np.ndarray
    envelope_mvc: np.ndarray
    flat: np.ndarray
    ready: bool
    t_last_sample_s: float
    samples: int


class EmgStage:
    """Chunks in, `EmgState` out (module docstring).

    Parameters
    ----------
    fs_hz : float
        Nominal rate of the stream, Hz (checked by the source before the first tick).
    n_channels : int
    mvc_level_v : array_like (n_channels,)
        Envelope at MVC (or the submaximal reference) per channel, V, all > 0.
    chain : EmgChainConfig
    flat_window_s, flat_threshold_v : float
    blanking_s : float
    """

    def __init__(self, fs_hz: float, n_channels: int, mvc_level_v, chain: EmgChainConfig = EmgChainConfig(),
                 flat_window_s: float = 0.5, flat_threshold_v: float = 1e-6, blanking_s: float = 0.005):
        level = np.asarray(mvc_level_v, float).reshape(-1)
        if level.shape != (n_channels,) or not np.all(level > 0) or not np.all(np.isfinite(level)):
            raise ConfigError(f"EMG: MVC levels must be {n_channels} positive numbers of volts, got {mvc_level_v!r}")
        self.fs_hz = float(fs_hz)
        self.n_channels = int(n_channels)
        self.level_v = level
        self.blanking_s = float(blanking_s)
        self.envelope = EmgEnvelope(self.fs_hz, self.n_channels, level, chain, blank_window_s=self.blanking_s,
                                    blank_pre_s=BLANK_PRE_S)
        self.flat_threshold_v = float(flat_threshold_v)
        self._window = np.zeros((max(2, int(round(flat_window_s * self.fs_hz))), self.n_channels))
        self._filled = 0
        self._pos = 0
        self._env = np.zeros(self.n_channels)
        self._act = np.zeros(self.n_channels)
        self._flat = np.zeros(self.n_channels, bool)
        self._t_last = float("nan")
        self.samples = 0
        self.blanked_samples = 0

    def step(self, samples_v, t_s, pulses: PulseTrain = NO_PULSES) -> EmgState:
        """Process one chunk.

        Parameters
        ----------
        samples_v : array_like (n, n_channels)
            Raw EMG, V.
        t_s : array_like (n,)
            Host time of each sample (LSL timestamps through the clock offset), s.
        pulses : PulseTrain
            The stimulation schedule as known when the chunk is processed.
        """
        x = np.array(samples_v, dtype=float, ndmin=2)
        if x.shape[1] != self.n_channels:
            raise ConfigError(f"EMG chunk has {x.shape[1]} channels, the stream was opened with {self.n_channels}")
        t = np.asarray(t_s, float).reshape(-1)
        if len(t) != len(x):
            raise ConfigError(f"EMG chunk: {len(x)} samples but {len(t)} timestamps")
        if len(x) == 0:
            return self.state()
        if not np.all(np.isfinite(x)):
            raise ConfigError("EMG chunk contains NaN or infinite samples")
        self._update_window(x)
        p = pulses.pulses(t[0] - self.blanking_s - 1.0, t[-1] + BLANK_PRE_S + 1e-9) \
            if (pulses.active and self.blanking_s > 0) else ()
        blk = self.envelope.process(x, t, p)
        self.blanked_samples += int(blk.blanked.sum())
        self._env = blk.envelope_v[-1].copy()
        self._act = blk.envelope_mvc[-1].copy()
        self._t_last = float(t[-1])
        self.samples += len(x)
        return self.state()

    def set_mvc_levels(self, mvc_level_v) -> None:
        """Replace the MVC levels (V per channel, all > 0): the next chunks are normalised by them."""
        level = np.asarray(mvc_level_v, float).reshape(-1)
        if level.shape != (self.n_channels,) or not np.all(level > 0) or not np.all(np.isfinite(level)):
            raise ConfigError(f"EMG: MVC levels must be {self.n_channels} positive numbers of volts, got "
                              f"{mvc_level_v!r}")
        self.envelope.set_mvc(level)
        self.level_v = level

    def _update_window(self, x):
        n, w = len(x), len(self._window)
        if n >= w:
            self._window[:] = x[-w:]
            self._pos = 0
        else:
            end = self._pos + n
            if end <= w:
                self._window[self._pos:end] = x
            else:
                k = w - self._pos
                self._window[self._pos:] = x[:k]
                self._window[:n - k] = x[k:]
            self._pos = end % w
        self._filled = min(w, self._filled + n)
        if self._filled == w:
            self._flat = np.ptp(self._window, axis=0) < self.flat_threshold_v

    def state(self) -> EmgState:
        act = np.clip(self._act, 0.0, 1.0)
        return EmgState(self._env.copy(), act, self._act.copy(), self._flat.copy(), self._filled == len(self._window),
                        self._t_last, self.samples)
