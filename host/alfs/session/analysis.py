"""What a session recording says, in numbers: cycles, forces, stimulation per channel, faults.

Read only through `alfs.recording.reader.open_recording` (the one reader). Used by `alfs report`, the
summary at the end of `alfs session` / `alfs demo`, and `alfs replay`.

Stimulation time and charge: the device's output is the last acknowledged setpoint (stim/acks) until the
next acknowledgement or until the governor zeroed it (events: disarm, pause, fault, close, stop); a channel
stimulates while its current is above 0. Charge per pulse phase = current x pulse width (1 mA x 1 µs = 1 nC);
pulses are delivered at the profile's frequency, so the charge over an interval dt is I PW f dt.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field

import numpy as np

from alfs.errors import RecordingFormatError

#: events/log codes after which the stimulator's output is zero.
ZERO_CODES = ("disarm", "pause", "fault", "close", "stop", "watchdog")


@dataclass
class ChannelStimulation:
    channel: int
    muscle: str
    time_s: float
    charge_uc: float
    peak: float
    cap: float
    unit: str


@dataclass
class SessionData:
    """The arrays of one recording (loaded once)."""

    path: str
    attrs: dict
    muscles: tuple
    ticks: dict
    commands: dict
    acks: dict
    events: list
    stim_channels: tuple
    profile: dict
    frequency_hz: float
    emg_samples: int
    sensor_samples: int
    duration_s: float
    t0_s: float
    closed_cleanly: bool
    settings: dict = field(default_factory=dict)
    forces: dict = field(default_factory=dict)

    @classmethod
    def load(cls, path) -> "SessionData":
        from alfs.recording.reader import open_recording

        with open_recording(path) as r:
            t = r.table("pipeline/ticks")
            if not len(t):
                raise RecordingFormatError(f"{path}: no control ticks recorded (an acquisition-only recording of "
                                           f"`alfs stream --record`? `alfs report` needs a session's)")
            ticks = {c: np.asarray(t.column(c)) for c in t.columns}
            cm = r.table("stim/commands")
            commands = {c: np.asarray(cm.column(c)) for c in cm.columns} if len(cm) else {}
            ak = r.table("stim/acks")
            acks = {c: np.asarray(ak.column(c)) for c in ak.columns} if len(ak) else {}
            events = r.table("events/log").rows()
            attrs = dict(r.attrs)
            try:
                profile = json.loads(attrs.get("profile", "") or "{}")
            except ValueError:
                profile = {}
            try:
                settings = json.loads(attrs.get("session_settings", "") or "{}")
            except ValueError:
                settings = {}
            freq = float((profile.get("stimulation") or {}).get("frequency_hz", float("nan")))
            t0 = float(attrs.get("start_host_s", ticks["t_host_s"][0]))
            end = float(np.nanmax(ticks["t_host_s"]))
            forces = _offline_forces(r, attrs, settings, ticks)
            return cls(str(path), attrs, tuple(r.layout.muscles), ticks, commands, acks, events,
                       tuple(r.layout.stim_channels), profile, freq, len(r.table("emg/samples")),
                       len(r.table("sensor/samples")), end - t0, t0, bool(r.closed_cleanly), settings, forces)

    # -- cycles ---------------------------------------------------------------------------------------------
    def onsets_s(self) -> np.ndarray:
        """Push onsets (host time of the device event), by the paper's offline method on the recorded raw
        forces (`_offline_forces`); if the raw forces cannot be rebuilt, the onsets the session confirmed."""
        if "onsets_s" in self.forces:
            return self.forces["onsets_s"]
        ev = self.ticks["phase_event"]
        return self.ticks["t_host_s"][np.array([e in ("onset_confirmed", "rhythm_reset") for e in ev], bool)]

    def cycles(self) -> list[tuple[float, float]]:
        """(start, end) of the complete cycles, host time, between consecutive onsets of a steady rhythm."""
        on = self.onsets_s()
        out = []
        periods = np.diff(on)
        if not len(periods):
            return out
        med = np.median(periods)
        for a, b in zip(on[:-1], on[1:]):
            if 0.5 * med <= b - a <= 1.5 * med:
                out.append((float(a), float(b)))
        return out

    def over_cycle(self, t_s, x, n_points: int = 101) -> np.ndarray:
        """x (n, k) time-normalised over each cycle: (n_cycles, n_points, k); linear interpolation."""
        t_s = np.asarray(t_s, float)
        x = np.asarray(x, float)
        if x.ndim == 1:
            x = x[:, None]
        out = []
        grid = np.linspace(0.0, 1.0, n_points)
        for a, b in self.cycles():
            sel = (t_s >= a - 0.05) & (t_s <= b + 0.05)
            if np.count_nonzero(sel) < 4:
                continue
            tt = a + grid * (b - a)
            out.append(np.column_stack([np.interp(tt, t_s[sel], x[sel, j]) for j in range(x.shape[1])]))
        return np.array(out) if out else np.empty((0, n_points, x.shape[1]))

    # -- stimulation ----------------------------------------------------------------------------------------
    def output_steps(self):
        """(t, setpoints (n, ch) current mA, pulse width µs) of the device's output, zeros inserted at zeroing
        events (module docstring)."""
        if not self.acks:
            return np.empty(0), np.empty((0, len(self.stim_channels))), np.empty((0, len(self.stim_channels)))
        ok = self.acks["ok"].astype(bool)
        t = list(self.acks["t_host_s"][ok])
        cur = list(self.acks["acknowledged_ma"][ok])
        pw = list(self.acks["pulse_width_us"][ok])
        n = len(self.stim_channels)
        for e in self.events:
            if e["code"] in ZERO_CODES or e["kind"] == "fault":
                t.append(float(e["t_host_s"]))
                cur.append(np.zeros(n))
                pw.append(np.zeros(n))
        order = np.argsort(t, kind="stable")
        return np.asarray(t)[order], np.asarray(cur)[order], np.asarray(pw)[order]

    @property
    def modulation(self) -> str:
        return str((self.profile.get("stimulation") or {}).get("modulation", "current"))

    def caps(self) -> dict:
        """Per channel: (cap, reason) the governor enforced, in the modulated quantity's unit: recomputed by
        the governor's own rule (`alfs.stim.governor.effective_caps`) from the recorded profile and the
        device limits the session ran with (attribute ``stimulator_limits``); without them (an older
        recording), the profile's maximum comfortable intensity."""
        try:
            from alfs.session.governor_replay import limits_from_json
            from alfs.stim.governor import effective_caps
            from alfs.stim.profile import parse_profile
            limits = limits_from_json(self.attrs.get("stimulator_limits", "") or "")
            return effective_caps(parse_profile(self.profile, f"{self.path} (recorded profile)"), limits)
        except Exception:             # noqa: BLE001 - an old or partial recording: the profile's numbers
            key = "max_comfortable_ma" if self.modulation == "current" else "max_comfortable_us"
            return {c.get("channel"): (float(c.get(key, float("nan"))), "max_comfortable")
                    for c in (self.profile.get("channel") or [])}

    def stimulation(self) -> list[ChannelStimulation]:
        """Per channel: time stimulating, charge, and the peak of the modulated quantity (mA, or µs with
        pulse-width modulation: the current is then the fixed one) against the governor's cap."""
        t, cur, pw = self.output_steps()
        chans = (self.profile.get("channel") or [])
        caps = self.caps()
        pulse_width = self.modulation == "pulse_width"
        unit = "µs" if pulse_width else "mA"
        out = []
        end = self.t0_s + self.duration_s
        for i, ch in enumerate(self.stim_channels):
            c = next((x for x in chans if x.get("channel") == ch), {})
            muscle = c.get("muscle", "?")
            cap = float(caps.get(ch, (float("nan"), ""))[0])
            if len(t):
                dt = np.diff(np.append(t, max(end, t[-1])))
                on = cur[:, i] > 0
                time_s = float(np.sum(dt[on]))
                charge = float(np.sum(cur[:, i] * pw[:, i] * dt) * self.frequency_hz / 1000.0)
                x = np.where(on, pw[:, i], 0.0) if pulse_width else cur[:, i]
                peak = float(np.max(x))
            else:
                time_s = charge = peak = 0.0
            out.append(ChannelStimulation(ch, muscle, time_s, charge, peak, cap, unit))
        return out

    def governed_at(self, t_s) -> np.ndarray:
        """The device's output intensity per channel at host times (piecewise constant): current, mA, or with
        pulse-width modulation the width of the stimulating channels, µs (the `stimulation` unit)."""
        t, cur, pw = self.output_steps()
        t_s = np.asarray(t_s, float)
        if not len(t):
            return np.zeros((len(t_s), len(self.stim_channels)))
        x = np.where(cur > 0, pw, 0.0) if self.modulation == "pulse_width" else cur
        k = np.searchsorted(t, t_s, side="right") - 1
        out = np.where(k[:, None] >= 0, x[np.maximum(k, 0)], 0.0)
        return out

    def faults(self) -> list[dict]:
        return [e for e in self.events if e["kind"] == "fault"]

    def summary(self) -> dict:
        cyc = self.cycles()
        tk = self.ticks
        return {
            "duration_s": self.duration_s, "pushes": int(len(self.onsets_s())),
            "cycle_s": (float(np.mean([b - a for a, b in cyc])), float(np.std([b - a for a, b in cyc])))
            if cyc else (math.nan, math.nan),
            "peak_tangential_n": _peak_abs(self.forces["tangential_n"] if self.forces else tk["tangential_n"]),
            "peak_radial_n": _peak_abs(self.forces["radial_n"] if self.forces else tk["radial_n"]),
            "ticks": int(len(tk["t_host_s"])), "sensor_samples": self.sensor_samples,
            "emg_samples": self.emg_samples, "stimulation": self.stimulation(), "faults": self.faults(),
            "closed_cleanly": self.closed_cleanly,
        }


def _peak_abs(x) -> float:
    """Largest |value| (a force held at -30 N all session is a peak of 30 N, not of the pushes' +2 N)."""
    x = np.abs(np.asarray(x, float))
    return float(np.nanmax(x)) if len(x) and np.isfinite(x).any() else math.nan


def _counts_to_force_n(record, retares, frame_index, counts_t, counts_r):
    """Forces (tangential, radial) N of joined counts: the record's offset until the first re-tare of the
    session, then each re-tare's offset from its frame (`frame_index` of the tangential sample) on."""
    ft, fr = (np.asarray(x, float) for x in record.counts_to_force_n(counts_t, counts_r))
    if not len(retares):
        return ft, fr
    for start, offset in zip(retares.column("frame_index"), np.asarray(retares.column("offset_counts"))):
        sel = frame_index >= int(start)
        if sel.any():
            ft[sel], fr[sel] = record.with_offset(offset).counts_to_force_n(counts_t[sel], counts_r[sel])
    return ft, fr


def _offline_forces(r, attrs, settings, ticks) -> dict:
    """The paper's offline force processing on the recorded raw frames: counts -> N with the session's
    (re-tared at start) calibration record and, from its frame on, the offset of each re-tare during the
    session (``session/retares``, as the session and `alfs replay` apply it), the radial chip held at the
    tangential chip's samples as the session does, zero-phase 7 Hz low-pass (section 2.5), moment =
    tangential x rim radius, pushes by the 1 N m threshold with hysteresis (alfs.signals.detect_pushes).
    Returns {} when the recording has no calibration (acquisition of raw counts only)."""
    from alfs.calibration.record import CalibrationRecord
    from alfs.errors import ConfigError
    from alfs.signals import detect_pushes
    from alfs.signals.lowpass import lowpass_offline

    try:
        rec = CalibrationRecord.from_dict(json.loads(attrs.get("calibration_record", "") or "null"), "recording")
    except (ValueError, TypeError, ConfigError):
        return {}
    s = r.table("sensor/samples")
    if not len(s):
        return {}
    chip, val, flags = s.column("chip"), s.column("value"), s.column("flags")
    th = s.column("t_host_s")
    order = np.argsort(s.column("frame_index"), kind="stable")
    fi = s.column("frame_index")
    t0, ct, cr, idx_f = [], [], [], []
    last_r = None
    for k in order:
        if int(flags[k]) & 0x05:          # TIMEOUT marker or SETTLING: not a usable value
            continue
        if chip[k] == 1:
            last_r = int(val[k])
        elif last_r is not None:
            t0.append(float(th[k]))
            ct.append(int(val[k]))
            cr.append(last_r)
            idx_f.append(int(fi[k]))
    if len(t0) < 50:
        return {}
    t0 = np.asarray(t0)
    ft, fr = _counts_to_force_n(rec, r.table("session/retares"), np.asarray(idx_f), np.asarray(ct, float),
                                np.asarray(cr, float))
    fs = (len(t0) - 1) / (t0[-1] - t0[0])
    cut = float((settings.get("force") or {}).get("cutoff_hz", 7.0))
    rim = float((settings.get("sensor") or {}).get("rim_radius_m", 0.27))
    f = lowpass_offline(np.column_stack([ft, fr]), fs, cut, what="recorded pushrim force")
    try:
        pushes = detect_pushes(f[:, 0] * rim, fs)
    except ConfigError:
        pushes = []
    idx = np.arange(len(t0))
    onsets = np.interp([p.onset_s * fs for p in pushes], idx, t0) if pushes else np.empty(0)
    return {"t_s": t0, "tangential_n": f[:, 0], "radial_n": f[:, 1], "onsets_s": np.asarray(onsets), "rate_hz": fs}
