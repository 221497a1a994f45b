"""The end-of-session summary: what was stimulated, for how long, with how much charge; what went wrong."""
from __future__ import annotations

import math

from alfs.session.analysis import SessionData


def summary_lines(path, data: SessionData | None = None) -> list[str]:
    d = data or SessionData.load(path)
    s = d.summary()
    cyc, sd = s["cycle_s"]
    out = [f"session {path}: {s['duration_s']:.1f} s, {s['pushes']} pushes"
           + (f", cycle {cyc:.2f} +- {sd:.2f} s" if math.isfinite(cyc) else "")
           + f", peak |force| tangential {s['peak_tangential_n']:.1f} N radial {s['peak_radial_n']:.1f} N",
           f"  recorded: {s['sensor_samples']} sensor samples, {s['ticks']} control ticks, {s['emg_samples']} EMG "
           f"samples; file closed {'cleanly' if s['closed_cleanly'] else 'NOT cleanly'}"]
    stim = [c for c in s["stimulation"]]
    if stim:
        out.append("  stimulated:")
        for c in stim:
            out.append(f"    ch {c.channel} {c.muscle:5s} {c.time_s:6.1f} s stimulating, peak {c.peak:5.1f} "
                       f"{c.unit} (cap {_cap_text(c.cap)} {c.unit}), charge {c.charge_uc / 1000:.2f} mC")
    else:
        out.append("  no stimulation in this session (acquisition only)")
    faults = s["faults"]
    if faults:
        out.append(f"  faults ({len(faults)}):")
        for f in faults[:10]:
            out.append(f"    {f['t_host_s'] - d.t0_s:6.1f} s [{f['code']}] {f['message'][:160]}")
    else:
        out.append("  faults: none")
    return out


def memory_summary_lines(summary, recording_only: bool = False) -> list[str]:
    """The end-of-session summary from what the session counted in memory (`LiveSession.stop`'s
    SessionSummary), for when the recording failed and cannot be read back: what was stimulated (the peak the
    device confirmed per channel, against the governor's cap), the faults, and what the file holds."""
    out = []
    if not recording_only:
        out.append(f"session {summary.path}: {summary.duration_s:.1f} s (from memory: the recording cannot be "
                   f"read back)")
        out.append(f"  counted: {summary.frames} sensor frames, {summary.ticks} control ticks, {summary.emg_samples} "
                   f"EMG samples, {summary.commands} governed commands, {summary.acks} writes the stimulator "
                   f"confirmed")
        if summary.peak_acknowledged or summary.caps:
            out.append("  stimulated (peak the device confirmed / the governor's cap):")
            for ch in sorted(set(summary.caps) | set(summary.peak_acknowledged)):
                cap = summary.caps.get(ch, float("nan"))
                out.append(f"    ch {ch}: peak {summary.peak_acknowledged.get(ch, 0.0):5.1f} {summary.unit} "
                           f"(cap {_cap_text(cap)} {summary.unit})")
        faults = summary.faults
        out.append(f"  faults latched at the end ({len(faults)}):" if faults else "  faults latched at the end: none")
        out.extend(f"    {f[:200]}" for f in faults[:10])
    if summary.recorder_failed_at_s is not None:
        out.append(f"  RECORDING FAILED {summary.recorder_failed_at_s:.1f} s into the session: the file holds what "
                   f"was flushed before (about the first {max(0.0, summary.recorder_failed_at_s):.0f} s); nothing "
                   f"after it was recorded, and arming was refused from then on")
    for msg in summary.recorder_faults[:3]:
        out.append(f"    recorder: {msg[:240]}")
    return out


def _cap_text(cap) -> str:
    if not math.isfinite(cap):
        return "-"
    return f"{cap:.0f}" if abs(cap - round(cap)) < 1e-9 else f"{cap:.1f}"


def device_lines(path) -> list[str]:
    """The sensor's identity and the peak raw forces (the calibration record's conversion of every sample)."""
    import json

    import numpy as np

    from alfs.recording.reader import open_recording
    d = SessionData.load(path)
    out = []
    try:
        ident = json.loads(d.attrs.get("firmware_identity", "") or "null")
    except ValueError:
        ident = None
    if ident:
        out.append(f"  device: firmware {ident.get('fw_version')} build {ident.get('build_id')} board "
                   f"{ident.get('board_id')} at {int(ident.get('baud_hundreds', 0)) * 100} baud")
    try:
        cal = json.loads(d.attrs.get("calibration_record", "") or "null")
    except ValueError:
        cal = None
    if cal and d.forces:
        from alfs.calibration.record import CalibrationRecord
        rec = CalibrationRecord.from_dict(cal, "recording")
        with open_recording(path) as r:
            s = r.table("sensor/samples")
            chip, val, flags = s.column("chip"), s.column("value"), s.column("flags")
            order = np.argsort(s.column("frame_index"), kind="stable")
            last = [None, None]
            peak = [0.0, 0.0]
            for k in order:
                if int(flags[k]) & 0x07:
                    continue
                last[int(chip[k])] = int(val[k])
                if last[0] is not None and last[1] is not None:
                    ft, fr = rec.counts_to_force_n(last[0], last[1])
                    peak = [max(peak[0], abs(ft)), max(peak[1], abs(fr))]
        out.append(f"  peak |force| (calibration {rec.sensor_id}): tangential {peak[0]:.1f} N, radial {peak[1]:.1f} N")
    return out
