"""The paper's model step on the project's own recordings (`alfs analyze SESSION.h5`).

A session recording has pushrim forces and EMG but no joint kinematics. The paper's pipeline
(alfs.analysis.pipeline) runs the model/controller on the mean cycle's forces and joint angles; here the angles
are the reference cycle's, the one the session's controller ran on (its precomputed tables are built on that
cycle's angles and correct for the measured force only, `alfs.control.precompute`). So the model step is
``estimate_cycle_activations(phase, mean tangential force, mean radial force, joint_angles_rad=None,
reference=<the session's reference cycle>, objective=<the session's>, force_bound=<the session's>)``, and the
estimated activations (EMA) are correlated with the measured ones (MMA: the EMG envelopes over the cycle) as in
the paper's section 2.8 (EMA-MMA, EMA-EMA, MMA-MMA).

The reference cycle is the session file's ``[tables] cycle`` (recorded in the ``session_settings``
attribute): "default" is the embedded cycle; a CSV path is looked up as recorded, then beside the recording.
A recording without session settings (``alfs stream --record``) ran no controller and gets no model step
(alfs.analysis.kinetics says so).
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from alfs.analysis.estimator import align_estimate, canonical_muscle, default_estimator
from alfs.errors import ConfigError
from alfs.signals.stats import classify, correlation_matrix, pearson

log = logging.getLogger(__name__)

#: What the output says about the joint angles the model ran on.
ANGLES_NOTE = ("joint angles of the session's reference cycle (the recording has no joint kinematics; the "
               "session's controller ran on the same cycle)")


@dataclass
class SessionModel:
    """The model step's outputs on a kinetics recording.

    Attributes
    ----------
    estimate : ActivationEstimate
        On the cycle grid without its last point (100 % is 0 %).
    ema : ndarray, shape (n_points, n_muscles)
        Estimated activations on the full 0-100 % grid, columns in ``muscles`` order.
    muscles : tuple of str
        The EMG channels that are model muscles (all model muscles when there is no EMG).
    reference_cycle : str
        Provenance of the cycle whose joint angles were used.
    settings : dict
        objective and force_bound passed to the estimator (the session's).
    correlations : dict
        "EMA-EMA", "EMA-MMA", "MMA-MMA": (r, p) matrices (only those that could be computed).
    ema_vs_mma : dict
        Per muscle: r, p and the paper's class, or r None and the reason.
    skipped_channels : tuple of str
        EMG channels that are not a model muscle (left out of the correlations).
    """

    estimate: object
    ema: np.ndarray
    muscles: tuple
    reference_cycle: str
    settings: dict
    correlations: dict = field(default_factory=dict)
    ema_vs_mma: dict = field(default_factory=dict)
    skipped_channels: tuple = ()


def _cycle_path(value: str, recording_path: str) -> Path:
    """The reference-cycle CSV the session named: as recorded, else beside the recording."""
    p = Path(value).expanduser()
    tried = [p] if p.is_absolute() else [p, Path(recording_path).parent / p]
    for cand in tried:
        if cand.is_file():
            return cand
    raise ConfigError(f"{recording_path}: the session ran on the reference cycle {value!r} ([tables] cycle), not "
                      f"found (tried {', '.join(map(str, tried))}); put it there, or run with --no-model")


def session_reference_cycle(rec):
    """(ReferenceCycle, {objective, force_bound}) the session of recording ``rec`` ran its control on."""
    from alfs.control.reference_cycle import default_cycle, load_cycle_csv

    tables = (rec.meta.get("session_settings") or {}).get("tables") or {}
    name = str(tables.get("cycle", "default") or "default")
    cycle = default_cycle() if name == "default" else load_cycle_csv(_cycle_path(name, rec.source))
    settings = {"objective": str(tables.get("objective", "activations")),
                "force_bound": str(tables.get("force_bound", "hill"))}
    return cycle, settings


def model_muscles(emg_names) -> tuple[tuple, tuple]:
    """(EMG channels that are model muscles, the others)."""
    names = tuple(emg_names or ())
    keep = tuple(n for n in names if canonical_muscle(n) == n)
    return keep, tuple(n for n in names if n not in keep)


def _diagonal(ema, mma, muscles) -> dict:
    """EMA-MMA r per muscle; a constant curve (no activity recorded, or none estimated) is reported, not hidden."""
    out = {}
    for j, m in enumerate(muscles):
        try:
            r, p = pearson(ema[:, j], mma[:, j], f"EMA vs MMA {m}")
            out[m] = {"r": r, "p": p, "class": str(classify(r, p))}
        except ConfigError as exc:
            out[m] = {"r": None, "p": None, "class": None, "reason": str(exc)}
    return out


def _matrices(ema, mma, muscles) -> dict:
    out = {}
    pairs = {"EMA-EMA": (ema, None)}
    if mma is not None:
        pairs.update({"EMA-MMA": (ema, mma), "MMA-MMA": (mma, None)})
    for key, (a, b) in pairs.items():
        try:
            out[key] = correlation_matrix(a, b, names=muscles)
        except ConfigError as exc:
            log.warning("%s correlations left out: %s", key, exc)
    return out


def run_session_model(forces_cycle, emg_cycle, emg_names, rec, estimator="auto") -> SessionModel:
    """The model step on the mean cycle of a kinetics recording.

    Parameters
    ----------
    forces_cycle : CycleCurves
        Tangential and radial force (N) over the kept cycles (0-100 %).
    emg_cycle : CycleCurves or None
        Normalised EMG envelopes over the same cycles (MMA), channels ``emg_names``.
    rec : KineticsRecording
        For the session's reference cycle and control settings.
    estimator : 'auto' or callable
        'auto': ``alfs.control.estimate.estimate_cycle_activations``; a callable with its signature.

    Raises
    ------
    ConfigError
        The estimator is not available, the session's reference cycle cannot be found, or the estimate's
        shape or muscle names do not fit.
    """
    if estimator == "auto":
        estimator = default_estimator()
    cycle, settings = session_reference_cycle(rec)
    pct = forces_cycle.pct
    f = forces_cycle.mean[:-1]          # 100 % is the next onset (0 %): the model gets 0..99 %
    est = estimator(pct[:-1], f[:, 0], f[:, 1], joint_angles_rad=None, reference=cycle, **settings)
    muscles, skipped = model_muscles(emg_names) if emg_cycle is not None else (tuple(est.muscle_names), ())
    if not muscles:
        raise ConfigError(f"{rec.source}: no EMG channel is named after a model muscle ({list(emg_names)}); run "
                          f"with --no-model")
    ema = align_estimate(est, muscles)
    if ema.shape[0] != pct.size - 1:
        raise ConfigError(f"model estimate: {ema.shape[0]} points, expected {pct.size - 1} (one per phase given)")
    ema = np.vstack([ema, ema[:1]])
    model = SessionModel(est, ema, muscles, cycle.provenance, settings, skipped_channels=skipped)
    mma = None
    if emg_cycle is not None:
        mma = emg_cycle.mean[:, [list(emg_names).index(m) for m in muscles]]
        model.ema_vs_mma = _diagonal(ema, mma, muscles)
    model.correlations = _matrices(ema, mma, muscles)
    return model


def model_summary(model: SessionModel) -> dict:
    """JSON-ready: what the model ran on, torque peaks, and the correlations (as alfs.analysis.pipeline's)."""
    torque = np.asarray(model.estimate.torque_nm, dtype=float)
    phase = np.asarray(model.estimate.phase_pct, dtype=float)
    out = {"joint_angles": ANGLES_NOTE, "reference_cycle": model.reference_cycle, **model.settings,
           "muscles": list(model.muscles), "skipped_emg_channels": list(model.skipped_channels),
           "peak_shoulder_torque_nm": float(np.max(np.abs(torque[:, 0]))),
           "peak_shoulder_at_pct": float(phase[int(np.argmax(np.abs(torque[:, 0])))]),
           "peak_elbow_torque_nm": float(np.max(np.abs(torque[:, 1]))),
           "peak_elbow_at_pct": float(phase[int(np.argmax(np.abs(torque[:, 1])))]),
           "max_abs_reserve_torque_nm": float(np.max(np.abs(np.asarray(model.estimate.reserve_torque_nm))))}
    corr = {}
    for key, (r, p) in model.correlations.items():
        rows, cols = key.split("-")
        corr[key] = {"rows": rows, "cols": cols, "muscles": list(model.muscles), "r": r.tolist(), "p": p.tolist(),
                     "class": [[str(classify(r[i, j], p[i, j])) for j in range(r.shape[1])]
                               for i in range(r.shape[0])]}
    return {"estimate": out, "correlations": corr, "ema_vs_mma": model.ema_vs_mma}


def model_lines(model: SessionModel) -> list[str]:
    """What a person reads: where the angles came from, then EMA-MMA per muscle."""
    lines = [f"model step on the mean cycle's forces and the {ANGLES_NOTE}: {model.reference_cycle[:100]}"]
    if model.skipped_channels:
        lines.append(f"  EMG channels not in the model, left out: {', '.join(model.skipped_channels)}")
    for m, v in model.ema_vs_mma.items():
        if v["r"] is None:
            lines.append(f"EMA-MMA {m}: not computed ({v['reason']})")
        else:
            lines.append(f"EMA-MMA {m}: r = {v['r']:.3f} (p = {v['p']:.2g}), {v['class']}")
    if not model.ema_vs_mma:
        lines.append("no EMG recorded: estimated activations only (no EMA-MMA)")
    return lines
