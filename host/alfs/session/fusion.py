"""Fusion: the controller's required activations and the measured voluntary ones -> stimulation targets.

- ``full``: target = required (the controller's activation, as if the person did nothing);
- ``assist_as_needed``: target = assist_gain x (required - voluntary), clipped to [0, 1]: stimulate only the
  deficit the person does not produce themselves.

Before fusion two gates apply, each with a reason that is recorded and shown:

- phase confidence below `min_confidence` (first push, a stop, a bump, a broken rhythm): every target 0
  (the phase, hence the muscle, is not known well enough to stimulate);
- EMG not usable (stale stream, flat channel, not ready) for a muscle whose voluntary activation fusion
  needs: the session file's policy: "fault" (the session raises a fault: zero and latched; `stale_emg`
  for a stale stream, `emg_flat` for a flat channel),
  "zero" (that muscle's target 0 while it lasts) or "required" (that muscle gets its required activation,
  as fusion "full", while it lasts). Never a silent guess. EMG that is merely not ready yet (its first
  flat-detection window is filling, the first half second) gives zero targets for those muscles, no fault.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from alfs.errors import ConfigError


class VoluntaryProfile:
    """The person's voluntary activation over the cycle, learnt from the last cycles, to predict it ahead.

    Why: the controller's required activation is asked for the phase `lead` ahead of the decision (so that
    stimulation anticipates the electromechanical delay), while the EMG envelope shows what the muscle did
    about `envelope_lag` ago (the causal 6 Hz envelope's delay, ~70 ms). Subtracting the one from the other
    would compare two moments 150 ms apart (a fifth of a cycle). Instead each envelope value is filed under
    the phase at which it was produced (the estimate minus (lead + lag) / period), averaged over cycles
    (exponential, weight `alpha` for the newest cycle), and fusion reads the profile at the target phase:
    the deficit is required(phase ahead) - voluntary(same phase, as in the last cycles). Propulsion repeats
    cycle to cycle, which is what makes this prediction sound; a bin not yet seen reads NaN (no guess).

    Parameters
    ----------
    n_muscles : int
    n_bins : int
        Phase bins over the cycle (40: 2.5 % each, ~2.5 ticks per bin at 80 Hz and 0.8 s cycles).
    alpha : float
        Weight of the newest value in its bin.
    """

    def __init__(self, n_muscles: int, n_bins: int = 40, alpha: float = 0.3):
        self.n_bins = int(n_bins)
        self.alpha = float(alpha)
        self.values = np.full((self.n_bins, int(n_muscles)), np.nan)

    def _bin(self, phase_pct: float) -> int:
        return int((phase_pct % 100.0) / 100.0 * self.n_bins) % self.n_bins

    def update(self, phase_pct: float, voluntary, usable) -> None:
        """File `voluntary` (per muscle) under `phase_pct`; muscles with ``usable[j]`` False are skipped."""
        if not math.isfinite(phase_pct):
            return
        row = self.values[self._bin(phase_pct)]
        for j, v in enumerate(voluntary):
            if usable[j] and math.isfinite(v):
                row[j] = v if math.isnan(row[j]) else row[j] + self.alpha * (v - row[j])

    def predict(self, phase_pct: float) -> tuple:
        """The profile at `phase_pct`, per muscle (NaN where that bin was never filled)."""
        if not math.isfinite(phase_pct):
            return (float("nan"),) * self.values.shape[1]
        return tuple(float(v) for v in self.values[self._bin(phase_pct)])


@dataclass(frozen=True, slots=True)
class FusionResult:
    """Targets (activations in [0, 1], one per muscle, the tick's muscle order) and why they are what they are.

    Attributes
    ----------
    target : tuple of float
    gated : str
        "" or the reason every target is 0 ("phase_confidence_low", "no_phase").
    emg_bad : tuple of str
        Per muscle: "" or why its EMG could not be used ("stale", "flat", "not_ready", "no_channel").
    fault : str
        "" or the message of a fault the policy asks for (policy "fault").
    fault_kind : str
        "" or that fault's FaultKind name: ``stale_emg`` (no fresh EMG), ``emg_flat`` (a flat channel).
    """

    target: tuple
    gated: str
    emg_bad: tuple
    fault: str
    fault_kind: str = ""


#: FaultKind of each reason a muscle's EMG is not usable (alfs.stim.faults); the first present wins.
EMG_BAD_KINDS = (("stale", "stale_emg"), ("flat", "emg_flat"))


def fuse(required, voluntary, emg_bad, *, fusion: str, assist_gain: float, policy: str,
         confidence: float, min_confidence: float, muscles) -> FusionResult:
    """Targets for one tick (module docstring).

    Parameters
    ----------
    required : sequence of float (n_muscles,)
        Required activations from the control tick (NaN when there was no phase).
    voluntary : sequence of float (n_muscles,)
        Voluntary activation per muscle in [0, 1] (NaN where not measured).
    emg_bad : sequence of str (n_muscles,)
        "" where the EMG of that muscle is usable, else why not.
    fusion : {"assist_as_needed", "full"}
    assist_gain : float
    policy : {"fault", "zero", "required"}
    confidence, min_confidence : float
    muscles : sequence of str
        Names, for messages.
    """
    n = len(required)
    zero = (0.0,) * n
    if fusion not in ("assist_as_needed", "full"):
        raise ConfigError(f"fusion: expected 'assist_as_needed' or 'full', got {fusion!r}")
    bad = tuple(emg_bad) if fusion == "assist_as_needed" else ("",) * n
    fault = ""
    if policy == "fault" and any(b and b != "not_ready" for b in bad):
        which = ", ".join(f"{m} ({b})" for m, b in zip(muscles, bad) if b and b != "not_ready")
        fault = f"EMG not usable for {which}: stimulation stopped (session policy 'fault')"
        kind = next((k for reason, k in EMG_BAD_KINDS if reason in bad), "stale_emg")
        return FusionResult(zero, "", bad, fault, kind)
    if any(math.isnan(r) for r in required):
        return FusionResult(zero, "no_phase", bad, "")
    if not confidence >= min_confidence:
        return FusionResult(zero, "phase_confidence_low", bad, "")
    out = []
    for j in range(n):
        r = required[j]
        if fusion == "full":
            a = r
        elif bad[j] == "not_ready":
            a = 0.0                         # the EMG is still filling its first window: no guess
        elif bad[j]:
            a = 0.0 if policy == "zero" else r
        else:
            a = assist_gain * (r - voluntary[j])
        out.append(0.0 if a < 0.0 else (1.0 if a > 1.0 else float(a)))
    return FusionResult(tuple(out), "", bad, fault)
