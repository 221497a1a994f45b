"""Force stage: raw HX711 counts of both chips -> calibrated, causally filtered forces and the moment.

How the two chips' rates are joined
-----------------------------------
The two HX711 run free at their own rates (80-95 Hz, never equal: one measured 93.4 Hz in "80 SPS"
mode). The stage ticks on each sample of chip 0 (tangential) and holds the last sample of chip 1
(radial), a zero-order hold whose age is at most one radial period (<= 12.5 ms) and is reported:

- the tangential force carries the propulsion moment, which defines the push and the phase: ticking on
  it gives the push detector and the force filter a stream at one (measured) uniform rate, which their
  designs assume (a tick on either chip would feed them irregular intervals);
- the calibration mixes both channels (cross-talk matrix), so a conversion needs both counts at once;
  the held radial count is the newest there is;
- ticking on both chips would double the control work for no new phase information: the radial force
  only enters the controller's J^T correction, which it moves by well under a sample's worth between
  two radial samples after the 7 Hz low-pass.

Per tick: counts -> N (calibration record, cross-talk removed), 4th-order Butterworth low-pass (causal,
state carried, steady state of the first sample, as `alfs.signals.lowpass.online_lowpass`; run by `SosStep`) of both forces
at the tangential chip's rate, moment = filtered tangential force x rim radius (paper section 2.5).
Samples flagged SETTLING (chip just powered up) are not used (the previous count is held); TIMEOUT
markers, SATURATED samples and the chip conditions of protocol v2 that make a value meaningless (DOUT stuck
low: not a conversion; CONSTANT: the same value 16 times, no live bridge does that; RATE_10SPS: the chip
runs at 10 SPS, not the rate the filter and the phase were built for) are force faults (`ForceTick.fault`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import signal

from alfs.errors import ConfigError
from alfs.signals.filters import FilterSpec

from alfs.protocol.constants import (FLAG_CONSTANT, FLAG_DOUT_STUCK_LOW, FLAG_RATE_10SPS, FLAG_SATURATED,
                                     FLAG_SETTLING, FLAG_TIMEOUT)


@dataclass(frozen=True, slots=True)
class ForceTick:
    """One tick's forces.

    Attributes
    ----------
    t_device_s : float
        Device time of the tangential sample, s (unwrapped).
    tangential_n, radial_n : float
        Filtered forces, N.
    tangential_raw_n, radial_raw_n : float
        Unfiltered calibrated forces, N.
    moment_nm : float
        Filtered tangential force x rim radius, N m.
    radial_age_s : float
        Device time since the held radial sample, s (NaN before the first one).
    fault : str
        "" or why these forces must not drive stimulation (the message names the chip).
    fault_kind : str
        "" or the FaultKind name of that fault: ``stale_force`` for a TIMEOUT marker (no conversion came),
        ``force_invalid`` for a value that is no measurement (saturated, a chip condition, not finite).
    """

    t_device_s: float
    tangential_n: float
    radial_n: float
    tangential_raw_n: float
    radial_raw_n: float
    moment_nm: float
    radial_age_s: float
    fault: str = ""
    fault_kind: str = ""


def filter_delay_s(fs_hz: float, cutoff_hz: float, order: int = 4) -> float:
    """Low-frequency group delay of the causal force low-pass, s.

    A ramp through a linear filter comes out delayed by the first moment of its impulse response, which is
    the group delay at 0 Hz; push onsets are such ramps, so the phase estimator subtracts this from the
    threshold crossings it sees on the filtered moment (45-70 ms for 7 Hz at 80-95 Hz sampling).
    """
    sos = signal.butter(order, cutoff_hz, btype="lowpass", fs=fs_hz, output="sos")
    b, a = signal.sos2tf(sos)
    _, gd = signal.group_delay((b, a), w=[1e-6], fs=fs_hz)
    return float(gd[0]) / fs_hz


class SosStep:
    """One sample at a time through a cascade of second-order sections (transposed direct form II, the
    structure scipy.signal.sosfilt uses), for a few channels, in plain floats.

    Why not scipy.signal.sosfilt per sample: it validates and reshapes its arguments on every call, which
    costs ~100 µs per sample against ~5 µs for the arithmetic of 2 channels x 2 sections; at 80-95 ticks/s
    that is 1-2 % of a core for nothing. The design is still scipy's (`FilterSpec.design` -> butter), the
    state starts in the steady state of the first sample (`scipy.signal.sosfilt_zi`, like
    `alfs.signals.lowpass.online_lowpass`), and a test checks the output against scipy's to 1e-12.
    """

    def __init__(self, sos, n_channels: int):
        self.sos = [tuple(float(v) for v in row) for row in np.asarray(sos, float)]
        self.n = int(n_channels)
        self._zi_unit = signal.sosfilt_zi(np.asarray(sos, float))      # (sections, 2) for a unit step
        self._z = None

    def step(self, x) -> list:
        """Filter one sample per channel (sequence of n floats); returns the n outputs."""
        if self._z is None:
            self._z = [[[float(z[0]) * float(x[c]), float(z[1]) * float(x[c])] for z in self._zi_unit]
                       for c in range(self.n)]
        out = []
        for c in range(self.n):
            v = float(x[c])
            zc = self._z[c]
            for k, (b0, b1, b2, _a0, a1, a2) in enumerate(self.sos):
                z = zc[k]
                y = b0 * v + z[0]
                z[0] = b1 * v - a1 * y + z[1]
                z[1] = b2 * v - a2 * y
                v = y
            out.append(v)
        return out


class LinearConversion:
    """A calibration record's counts -> N, with its force matrix computed once.

    `CalibrationRecord.counts_to_force_n` inverts the sensitivity matrix at every call (~100 µs with numpy);
    this does the same arithmetic, (t - offset_t, r - offset_r) through ``force_matrix_n_per_count``, with
    the matrix taken once (the record is fixed for the session).
    """

    def __init__(self, record):
        m = record.force_matrix_n_per_count
        self.record = record
        self.offset_counts = record.offset_counts
        self._o = (float(record.offset_counts[0]), float(record.offset_counts[1]))
        self._m = (float(m[0, 0]), float(m[0, 1]), float(m[1, 0]), float(m[1, 1]))

    def counts_to_force_n(self, tangential_counts, radial_counts):
        t = float(tangential_counts) - self._o[0]
        r = float(radial_counts) - self._o[1]
        m00, m01, m10, m11 = self._m
        return m00 * t + m01 * r, m10 * t + m11 * r


class ForceStage:
    """counts -> N -> causal low-pass -> moment, ticking on chip 0 (see the module docstring).

    Parameters
    ----------
    converter : object with ``counts_to_force_n(tangential_counts, radial_counts) -> (t_n, r_n)``
        The (re-tared) calibration record.
    tick_rate_hz : float
        Rate of the tangential chip (measured at start; recorded for replay), Hz.
    cutoff_hz : float
        Low-pass cutoff, Hz.
    rim_radius_m : float
    """

    def __init__(self, converter, tick_rate_hz: float, cutoff_hz: float = 7.0, rim_radius_m: float = 0.27):
        if not (isinstance(tick_rate_hz, (int, float)) and math.isfinite(tick_rate_hz) and tick_rate_hz > 2 * cutoff_hz):
            raise ConfigError(f"force stage: tick rate {tick_rate_hz!r} Hz must be above twice the cutoff "
                              f"({cutoff_hz} Hz)")
        self.converter = LinearConversion(converter) if hasattr(converter, "force_matrix_n_per_count") else converter
        self.tick_rate_hz = float(tick_rate_hz)
        self.cutoff_hz = float(cutoff_hz)
        self.rim_radius_m = float(rim_radius_m)
        self.delay_s = filter_delay_s(self.tick_rate_hz, self.cutoff_hz)
        self._filter = SosStep(FilterSpec("lowpass", self.cutoff_hz, 4).design(self.tick_rate_hz, "pushrim force"), 2)
        self._counts = [None, None]
        self._t_radial_s = None
        self.settling_skipped = [0, 0]

    def set_offset_counts(self, offset_counts) -> None:
        """A re-tare during the session (the operator's `r`): counts -> N with this unloaded offset from the
        next sample on; the calibration matrix and the filter's state are kept."""
        rec = getattr(self.converter, "record", None)
        if rec is None or not hasattr(rec, "with_offset"):
            raise ConfigError("force stage: this converter has no calibration record to re-tare")
        self.converter = LinearConversion(rec.with_offset(offset_counts))

    def step(self, chip: int, value_counts: int, flags: int, t_device_s: float) -> ForceTick | None:
        """Feed one SAMPLE frame's fields; returns a ForceTick on chip-0 samples, else None.

        A TIMEOUT marker or a SATURATED sample of either chip returns a ForceTick whose `fault` says so
        (on chip 1 too: a fault must not wait for the next tangential sample).
        """
        if chip not in (0, 1):
            raise ConfigError(f"force stage: chip must be 0 or 1, got {chip!r}")
        name = "tangential (chip 0)" if chip == 0 else "radial (chip 1)"
        if flags & FLAG_TIMEOUT:
            return self._fault_tick(t_device_s, f"{name} HX711 gave no data for more than 3 periods "
                                                f"(TIMEOUT marker): check its wiring and supply", "stale_force")
        if flags & FLAG_SATURATED:
            return self._fault_tick(t_device_s, f"{name} HX711 saturated ({value_counts} counts): force beyond "
                                                f"the sensor's range or a broken bridge wire")
        if flags & FLAG_DOUT_STUCK_LOW:
            return self._fault_tick(t_device_s, f"{name} HX711 DOUT stuck low: the value is not a conversion "
                                                f"(chip unpowered or its data line shorted); `alfs check-sensor`")
        if flags & FLAG_CONSTANT:
            return self._fault_tick(t_device_s, f"{name} HX711 gives the same value ({value_counts}) again and "
                                                f"again: no live bridge does that (load cell unplugged?); "
                                                f"`alfs check-sensor`")
        if flags & FLAG_RATE_10SPS:
            return self._fault_tick(t_device_s, f"{name} HX711 runs at 10 SPS (its RATE pin is low): the filter "
                                                f"and the phase need the 80 SPS mode; see docs/wiring.md")
        if flags & FLAG_SETTLING:
            self.settling_skipped[chip] += 1
        else:
            self._counts[chip] = value_counts
            if chip == 1:
                self._t_radial_s = t_device_s
        if chip == 1:
            return None
        if self._counts[0] is None or self._counts[1] is None:
            return None                      # both channels needed for one conversion
        ft, fr = self.converter.counts_to_force_n(self._counts[0], self._counts[1])
        ft, fr = float(ft), float(fr)
        if not (math.isfinite(ft) and math.isfinite(fr)):
            return self._fault_tick(t_device_s, f"calibration gave a non-finite force ({ft}, {fr} N) from counts "
                                                f"{self._counts}: calibration record damaged?")
        y = self._filter.step((ft, fr))
        age = t_device_s - self._t_radial_s if self._t_radial_s is not None else float("nan")
        return ForceTick(t_device_s, y[0], y[1], ft, fr, y[0] * self.rim_radius_m, age)

    def _fault_tick(self, t_device_s, message, kind="force_invalid"):
        nan = float("nan")
        return ForceTick(t_device_s, nan, nan, nan, nan, nan, nan, message, kind)
