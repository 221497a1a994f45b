"""The push and cycle analysis of a pushrim kinetics recording (no joint angles): `alfs analyze` on the project's
own recordings (``.h5``), Kinetics Toolkit files and SmartWheel exports.

The same signal chain as the paper's pipeline (alfs.analysis.pipeline, section 2.5): the moment about the axle
low-passed at 7 Hz with zero phase, pushes by the hysteresis detector (onset above 1 N·m), cycles from onset to
onset, the first ``drop_cycles`` dropped and ``keep_cycles`` kept, every curve time-normalised over the cycle
and over the push; EMG (when recorded) enveloped with the paper's chain and normalised by the recorded MVC
levels, else by each muscle's peak of the mean cycle. Labelled events (Kinetics Toolkit's push / recovery) are
matched to the detected pushes.

The model step (``estimator``, what `alfs analyze` runs unless ``--no-model``): on the project's own recordings
the paper's model/controller on the mean cycle's forces with the joint angles of the session's reference cycle
(the recording has no joint kinematics; alfs.analysis.session_model), and the EMA-MMA correlations. Kinetics
Toolkit and SmartWheel files have neither joint angles nor a session's reference cycle: no model step.
"""
from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from alfs.analysis.recording import KineticsRecording
from alfs.errors import ConfigError
from alfs.signals.cycles import (CycleCurves, PushDetectorConfig, cycles_from_pushes, detect_pushes,
                                 normalise_cycles, select_cycles)
from alfs.signals.emg import EmgChainConfig, emg_envelope_offline
from alfs.signals.lowpass import FORCE_CUTOFF_HZ, lowpass_offline

log = logging.getLogger(__name__)

#: A labelled event and a detected one further apart than this are not the same event, s.
EVENT_MATCH_S = 0.25


@dataclass(frozen=True)
class KineticsConfig:
    """Settings (defaults: the paper's section 2.5)."""

    force_cutoff_hz: float = FORCE_CUTOFF_HZ
    filter_order: int = 4
    detector: PushDetectorConfig = PushDetectorConfig()
    drop_cycles: int = 2
    keep_cycles: int | None = 10
    n_points: int = 101
    emg: EmgChainConfig = EmgChainConfig()


@dataclass
class KineticsResult:
    """What :func:`analyze_kinetics` found; :meth:`summary` is its machine-readable form."""

    recording: KineticsRecording
    config: KineticsConfig
    pushes: list
    cycles_all: list
    cycles: list
    selection: str
    moment_cycle: CycleCurves | None = None
    moment_push: CycleCurves | None = None
    forces_cycle: CycleCurves | None = None
    forces_push: CycleCurves | None = None
    emg_cycle: CycleCurves | None = None
    emg_normalisation: str = ""
    peak_moment_nm: np.ndarray = field(default_factory=lambda: np.empty(0))
    event_match: dict | None = None
    model: object = None            # alfs.analysis.session_model.SessionModel
    model_note: str = "not run"

    def summary(self) -> dict:
        rec, cfg = self.recording, self.config
        durations = np.array([c.duration_s for c in self.cycles])
        push_pct = np.array([c.push_pct for c in self.cycles])
        push_s = np.array([p.duration_s for p in self.pushes])

        def ms(a):
            return {"mean": float(a.mean()) if a.size else None,
                    "sd": float(a.std(ddof=1)) if a.size > 1 else (0.0 if a.size else None)}

        out = {
            "source": rec.source, "kind": rec.kind, "meta": rec.meta,
            "rate_hz": rec.moment.fs_hz, "duration_s": rec.moment.data.shape[0] / rec.moment.fs_hz,
            "rim_radius_m": rec.rim_radius_m,
            "config": {"force_cutoff_hz": cfg.force_cutoff_hz, "filter_order": cfg.filter_order,
                       "push_on_threshold_nm": cfg.detector.on_threshold_nm,
                       "push_off_threshold_nm": cfg.detector.off_threshold_nm,
                       "min_push_s": cfg.detector.min_push_s, "min_recovery_s": cfg.detector.min_recovery_s,
                       "drop_cycles": cfg.drop_cycles, "keep_cycles": cfg.keep_cycles, "n_points": cfg.n_points},
            "pushes": [{"onset_s": p.onset_s, "end_s": p.end_s, "duration_s": p.duration_s,
                        "peak_moment_nm": float(m)} for p, m in zip(self.pushes, self.peak_moment_nm)],
            "n_pushes": len(self.pushes), "n_cycles_found": len(self.cycles_all), "selection": self.selection,
            "cycles": [{"onset_s": c.onset_s, "push_end_s": c.push_end_s, "end_s": c.end_s,
                        "duration_s": c.duration_s, "push_pct": c.push_pct} for c in self.cycles],
            "cycle_time_s": ms(durations), "push_pct": ms(push_pct), "push_time_s": ms(push_s),
            "peak_moment_nm": ms(np.asarray(self.peak_moment_nm)),
            "emg": None if self.emg_cycle is None else {"channels": list(rec.emg.names),
                                                        "normalisation": self.emg_normalisation},
            "labelled_events": self.event_match,
            "model_step": self.model_note, "estimate": None, "correlations": {},
        }
        if self.model is not None:
            from alfs.analysis.session_model import model_summary
            out.update(model_summary(self.model))
        return out


def _peaks(moment, fs, pushes, t0):
    out = []
    for p in pushes:
        a = int(np.floor((p.onset_s - t0) * fs))
        b = int(np.ceil((p.end_s - t0) * fs)) + 1
        out.append(float(np.max(moment[max(a, 0):max(b, a + 1)])))
    return np.asarray(out)


def _match(events, pushes):
    """Labelled push onsets ('push') and ends ('recovery') against the detected ones."""
    labelled_on = [t for t, n in events if n == "push"]
    labelled_end = [t for t, n in events if n == "recovery"]
    if not labelled_on and not labelled_end:
        return None
    on = np.array([p.onset_s for p in pushes])
    end = np.array([p.end_s for p in pushes])

    def pair(labels, found):
        errs, unmatched = [], 0
        for t in labels:
            if found.size and np.min(np.abs(found - t)) <= EVENT_MATCH_S:
                errs.append(float(found[np.argmin(np.abs(found - t))] - t))
            else:
                unmatched += 1
        return errs, unmatched

    e_on, u_on = pair(labelled_on, on)
    e_end, u_end = pair(labelled_end, end)
    extra = sum(1 for t in on if not labelled_on or np.min(np.abs(np.asarray(labelled_on) - t)) > EVENT_MATCH_S)
    return {"labelled_pushes": len(labelled_on), "matched_onsets": len(e_on), "unmatched_onsets": u_on,
            "onset_error_s": e_on, "matched_ends": len(e_end), "unmatched_ends": u_end, "end_error_s": e_end,
            "detected_without_label": int(extra), "match_window_s": EVENT_MATCH_S}


def analyze_kinetics(rec: KineticsRecording, config: KineticsConfig = KineticsConfig(),
                     estimator=None) -> KineticsResult:
    """Pushes, cycles and the curves over them; with ``estimator`` ('auto' or a callable with the signature of
    ``estimate_cycle_activations``) and a session recording, the model step and the EMA-MMA correlations.

    Raises
    ------
    ConfigError
        No pushes, or not a single complete cycle.
    """
    m = rec.moment
    what = f"moment of {rec.source}"
    moment = lowpass_offline(m.data[:, 0], m.fs_hz, config.force_cutoff_hz, config.filter_order, what)
    t0 = m.t0_s
    pushes = detect_pushes(moment, m.fs_hz, config.detector, what)
    pushes = [type(p)(p.onset_s + t0, p.end_s + t0, p.onset_index, p.end_index) for p in pushes]
    cycles_all = cycles_from_pushes(pushes)
    if not pushes:
        raise ConfigError(f"{rec.source}: no push found (the moment about the axle never stayed above "
                          f"{config.detector.on_threshold_nm:g} N·m for {config.detector.min_push_s:g} s)")
    result = KineticsResult(rec, config, pushes, cycles_all, [], "", peak_moment_nm=_peaks(moment, m.fs_hz, pushes, t0))
    result.event_match = _match(rec.events, pushes)
    if not cycles_all:
        result.selection = "no complete cycle (a single push)"
        result.model_note = "not run: no complete cycle"
        return result
    try:
        cycles = select_cycles(cycles_all, config.drop_cycles, config.keep_cycles, rec.source)
        result.selection = (f"cycles {config.drop_cycles + 1}-{config.drop_cycles + len(cycles)} of "
                            f"{len(cycles_all)} (drop {config.drop_cycles}, keep "
                            f"{config.keep_cycles if config.keep_cycles else 'all'})")
    except ConfigError:
        cycles = cycles_all
        result.selection = (f"all {len(cycles_all)} cycles: fewer than drop {config.drop_cycles} + keep "
                            f"{config.keep_cycles} were found")
        log.info("%s: %s", rec.source, result.selection)
    result.cycles = cycles
    n = config.n_points
    t = m.t_s
    cyc = [(c.onset_s, c.end_s) for c in cycles]
    push = [(c.onset_s, c.push_end_s) for c in cycles]
    result.moment_cycle = normalise_cycles(t, moment, cyc, n, what)
    result.moment_push = normalise_cycles(t, moment, push, n, what)
    if rec.forces is not None:
        fw = f"forces of {rec.source}"
        forces = lowpass_offline(rec.forces.data, rec.forces.fs_hz, config.force_cutoff_hz, config.filter_order, fw)
        result.forces_cycle = normalise_cycles(rec.forces.t_s, forces, cyc, n, fw)
        result.forces_push = normalise_cycles(rec.forces.t_s, forces, push, n, fw)
    if rec.emg is not None:
        ew = f"EMG of {rec.source}"
        te = rec.emg.t_s
        if te[0] <= cyc[0][0] and te[-1] >= cyc[-1][1]:
            env = emg_envelope_offline(rec.emg.data, rec.emg.fs_hz, config.emg, ew)
            curves = normalise_cycles(te, env, cyc, n, ew)
            mvc = rec.emg_mvc_v or {}
            if all(name in mvc for name in rec.emg.names):
                level = np.array([mvc[name] for name in rec.emg.names])
                result.emg_normalisation = "MVC levels of the recorded profile"
            else:
                level = curves.mean.max(axis=0)
                result.emg_normalisation = "each muscle's peak of the mean cycle (no MVC levels recorded)"
            result.emg_cycle = CycleCurves(curves.pct, curves.curves / level)
        else:
            log.warning("%s: the EMG does not cover the selected cycles; EMG curves left out", rec.source)
    _model_step(result, estimator)
    return result


def _model_step(result: KineticsResult, estimator) -> None:
    """Run the model step when asked and possible; say why not otherwise (``model_note``)."""
    rec = result.recording
    if estimator is None:
        result.model_note = "not run (no estimator: --no-model)"
    elif rec.kind != "alfs" or result.forces_cycle is None:
        result.model_note = ("not run: no joint angles and no session reference cycle (pushrim kinetics of another "
                             "system)")
    elif not rec.meta.get("session_settings"):
        result.model_note = ("not run: no joint angles and no session settings (a recording of `alfs stream "
                             "--record`: no reference cycle ran)")
    else:
        from alfs.analysis.session_model import ANGLES_NOTE, run_session_model
        names = rec.emg.names if rec.emg is not None else ()
        result.model = run_session_model(result.forces_cycle, result.emg_cycle, names, rec, estimator)
        result.model_note = f"run on the mean cycle's measured forces and the {ANGLES_NOTE}"


def curves_table(result: KineticsResult):
    """Column names and rows of the averaged curves (cycle_pct; moment, forces and EMG: mean and sd over the
    cycle; ``push_*`` columns over the push phase)."""
    if result.moment_cycle is None:
        return ["cycle_pct"], np.empty((0, 1))
    cols, data = ["cycle_pct"], [result.moment_cycle.pct]

    def add(name, curves, j):
        cols.extend([f"{name}_mean", f"{name}_sd"])
        data.extend([curves.mean[:, j], curves.sd[:, j]])

    add("moment_nm", result.moment_cycle, 0)
    add("push_moment_nm", result.moment_push, 0)
    if result.forces_cycle is not None:
        for j, name in enumerate(result.recording.forces.names):
            add(name, result.forces_cycle, j)
            add("push_" + name, result.forces_push, j)
    if result.emg_cycle is not None:
        for j, name in enumerate(result.recording.emg.names):
            add(f"emg_{name}", result.emg_cycle, j)
    if result.model is not None:
        for j, name in enumerate(result.model.muscles):
            cols.append(f"ema_{name}")
            data.append(result.model.ema[:, j])
    return cols, np.column_stack(data)


def write_kinetics_report(result: KineticsResult, out_dir) -> tuple[dict, list[str]]:
    """Write summary.json and curves.csv to ``out_dir``; return the summary and the lines to show a person."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    s = result.summary()
    cols, table = curves_table(result)
    np.savetxt(out / "curves.csv", table, delimiter=",", header=",".join(cols), comments="", fmt="%.6g")
    s["outputs"] = ["summary.json", "curves.csv"]
    (out / "summary.json").write_text(json.dumps(s, indent=2, default=float) + "\n")
    lines = [f"{s['n_pushes']} pushes, {s['n_cycles_found']} complete cycles ({s['selection']})"]
    if s["cycles"]:
        lines.append(f"cycle {s['cycle_time_s']['mean']:.2f} ± {s['cycle_time_s']['sd']:.2f} s, push "
                     f"{s['push_pct']['mean']:.1f} ± {s['push_pct']['sd']:.1f} % of the cycle, peak moment "
                     f"{s['peak_moment_nm']['mean']:.1f} ± {s['peak_moment_nm']['sd']:.1f} N·m")
    ev = s["labelled_events"]
    if ev:
        lines.append(f"labelled pushes: {ev['matched_onsets']} of {ev['labelled_pushes']} found within "
                     f"{ev['match_window_s']:g} s, {ev['detected_without_label']} detected without a label")
    if s["emg"]:
        lines.append(f"EMG {', '.join(s['emg']['channels'])} over the cycle, normalised by "
                     f"{s['emg']['normalisation']}")
    if result.model is not None:
        from alfs.analysis.session_model import model_lines
        lines.extend(model_lines(result.model))
    elif result.recording.kind == "alfs":
        lines.append(f"model step {result.model_note}")
    lines.append(f"written to {out}")
    return s, lines
