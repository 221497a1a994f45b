"""`alfs report SESSION.h5`: the session's summary and figures like the paper's, as markdown + PNG.

Figures (one PNG, three rows), over the propulsion cycle from one confirmed push onset to the next
(time-normalised 0-100 %): forces (tangential, radial; mean +- sd over the complete cycles, as the paper's
Fig. 8-10 show them), stimulation intensity per channel (the device's acknowledged output) and per muscle the
voluntary activation (EMG envelope / MVC) against the controller's required activation and the stimulated
target. Intensities and activations are bounded (>= 0, activations <= 1) and skewed (zero for most of the
cycle): their band is the median with the 10th-90th percentile range, which stays within the values that
occurred (a mean - sd band went below 0 mA).
"""
from __future__ import annotations

import logging
import math
from pathlib import Path

import numpy as np

from alfs.session.analysis import SessionData
from alfs.session.summary import _cap_text, summary_lines

log = logging.getLogger(__name__)


BAND_PERCENTILES = (10.0, 90.0)


def band_stats(curves, spread: str = "sd"):
    """(centre, low, high) per point of `curves` (n_cycles, n_points), cycles with a non-finite value left
    out (None if none is left). spread "sd": mean and mean +- sd; "percentile": the median and the
    `BAND_PERCENTILES` (within the range of the values, so never below 0 for an intensity)."""
    curves = np.asarray(curves, float)
    curves = curves[np.all(np.isfinite(curves), axis=1)]
    if curves.shape[0] == 0:
        return None
    if spread == "sd":
        m, sd = curves.mean(axis=0), curves.std(axis=0)
        return m, m - sd, m + sd
    lo, hi = BAND_PERCENTILES
    return (np.median(curves, axis=0), np.percentile(curves, lo, axis=0), np.percentile(curves, hi, axis=0))


def _band(ax, x, curves, label, color=None, spread: str = "percentile"):
    st = band_stats(curves, spread)
    if st is None:
        return
    m, lo, hi = st
    line, = ax.plot(x, m, label=label, color=color)
    ax.fill_between(x, lo, hi, alpha=0.2, color=line.get_color())


def figure(data: SessionData, path) -> Path:
    """Write the PNG; returns its path."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tk = data.ticks
    t = tk["t_host_s"]
    x = np.linspace(0, 100, 101)
    n_cyc = len(data.cycles())
    muscles = data.muscles
    fig = plt.figure(figsize=(13, 10), constrained_layout=True)
    gs = fig.add_gridspec(3, 6)
    ax = fig.add_subplot(gs[0, :3])
    fo = data.forces
    if fo:
        f = data.over_cycle(fo["t_s"], np.column_stack([fo["tangential_n"], fo["radial_n"]]))
        src = "zero-phase 7 Hz, as the paper"
    else:
        f = data.over_cycle(tk["sample_t_host_s"], np.column_stack([tk["tangential_n"], tk["radial_n"]]))
        src = "the session's causal filter"
    if f.shape[0]:
        _band(ax, x, f[:, :, 0], "tangential", spread="sd")
        _band(ax, x, f[:, :, 1], "radial", spread="sd")
    ax.set_title(f"pushrim forces ({src}; mean +- sd, {n_cyc} cycles)")
    ax.set_xlabel("cycle (%)")
    ax.set_ylabel("N")
    ax.legend()
    ax2 = fig.add_subplot(gs[0, 3:])
    if data.stim_channels:
        cur = data.governed_at(t)
        curves = data.over_cycle(t, cur)
        chans = {c.get("channel"): c.get("muscle") for c in (data.profile.get("channel") or [])}
        for i, ch in enumerate(data.stim_channels):
            if curves.shape[0]:
                _band(ax2, x, curves[:, :, i], f"ch {ch} {chans.get(ch, '')}")
        ax2.legend(fontsize=8, ncol=2)
    ax2.set_title("stimulation intensity (acknowledged by the device; median, 10-90th percentile)")
    ax2.set_xlabel("cycle (%)")
    ax2.set_ylabel("µs (pulse width)" if data.modulation == "pulse_width" else "mA")
    req = data.over_cycle(t, tk["required_activation"])
    vol = data.over_cycle(t, tk["voluntary_activation"])
    tgt = data.over_cycle(t, tk["fused_activation"])
    for j, m in enumerate(muscles[:6]):
        a = fig.add_subplot(gs[1 + j // 3, 2 * (j % 3):2 * (j % 3) + 2])
        if req.shape[0]:
            _band(a, x, req[:, :, j], "required")
            if np.isfinite(vol[:, :, j]).any():
                _band(a, x, vol[:, :, j], "voluntary (EMG / MVC)")
            _band(a, x, tgt[:, :, j], "stimulated target")
        a.set_ylim(-0.02, 1.02)
        a.set_title(m)
        a.set_xlabel("cycle (%)")
        if j % 3 == 0:
            a.set_ylabel("activation")
        if j == 0:
            a.legend(fontsize=8)
    fig.suptitle(f"{Path(data.path).name}: forces, stimulation and activations over the propulsion cycle")
    out = Path(path)
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return out


def markdown(data: SessionData, png_name: str) -> str:
    s = data.summary()
    cyc, sd = s["cycle_s"]
    settings = data.settings
    ctl = settings.get("control", {})
    ph = settings.get("phase", {})
    lines = [f"# Session report: {Path(data.path).name}", "",
             f"- software: {data.attrs.get('software_version', '?')}; recorded {data.attrs.get('created_utc', '?')}",
             f"- fusion `{ctl.get('fusion', '?')}` (assist gain {ctl.get('assist_gain', '?')}), lead "
             f"{ph.get('lead_ms', '?')} ms; reference cycle: {data.attrs.get('reference_cycle', '?')[:100]}",
             f"- file closed {'cleanly' if s['closed_cleanly'] else '**not cleanly** (the session was interrupted)'}",
             "", "## Summary", "", "| quantity | value |", "|---|---|",
             f"| duration | {s['duration_s']:.1f} s |", f"| pushes | {s['pushes']} |",
             f"| cycle time | {cyc:.3f} +- {sd:.3f} s |" if math.isfinite(cyc) else "| cycle time | - |",
             f"| peak \\|tangential force\\| | {s['peak_tangential_n']:.1f} N |",
             f"| peak \\|radial force\\| | {s['peak_radial_n']:.1f} N |",
             f"| sensor samples / control ticks / EMG samples | {s['sensor_samples']} / {s['ticks']} / "
             f"{s['emg_samples']} |", "", "## Stimulation per channel", ""]
    if s["stimulation"]:
        lines += ["| channel | muscle | stimulating | peak | cap (the governor's) | charge |",
                  "|---|---|---|---|---|---|"]
        for c in s["stimulation"]:
            lines.append(f"| {c.channel} | {c.muscle} | {c.time_s:.1f} s | {c.peak:.1f} {c.unit} | "
                         f"{_cap_text(c.cap)} {c.unit} | {c.charge_uc / 1000:.3f} mC |")
    else:
        lines.append("No stimulation (acquisition only).")
    lines += ["", "## Faults", ""]
    if s["faults"]:
        for f in s["faults"]:
            lines.append(f"- {f['t_host_s'] - data.t0_s:.2f} s `{f['code']}` ({f['source']}): {f['message']}")
    else:
        lines.append("None.")
    lines += ["", "## Over the cycle", "", f"![forces, intensities and activations over the cycle]({png_name})", "",
              "Over the complete cycles (confirmed push onset to the next): forces mean +- sd; intensities and "
              "activations median with the 10th-90th percentile (bounded quantities). Intensities are the device's "
              "acknowledged output; activations: required by the controller, voluntary from EMG (envelope / MVC), "
              "and the stimulated target after fusion.", ""]
    return "\n".join(lines)


def write_report(rec_path, out_dir=None) -> dict:
    """report.md + report.png next to the recording (or in `out_dir`); returns their paths."""
    rec_path = Path(rec_path)
    out = Path(out_dir) if out_dir else rec_path.parent
    out.mkdir(parents=True, exist_ok=True)
    data = SessionData.load(rec_path)
    stem = rec_path.stem
    png = figure(data, out / f"{stem}_report.png")
    md = out / f"{stem}_report.md"
    md.write_text(markdown(data, png.name), encoding="utf-8")
    return {"report_md": md, "report_png": png}


__all__ = ["figure", "markdown", "summary_lines", "write_report"]
