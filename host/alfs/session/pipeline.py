"""The session's pipeline: the pure stages wired together, one call per input, one record per decision.

    SAMPLE frame ──► ForceStage ──► PhaseEstimator ──► OnlineTick ──► fuse ──► mapper ──► Decision
                     (counts->N,     (phase at now      (required      (targets)  (requested
                      filter,         + lead,            activations)              intensities)
                      moment)         confidence)           ▲
    EMG chunk ────► EmgStage (envelopes, voluntary activation, flat) ──┘ (latest state, held)

No I/O, no clock: every call carries its times. `alfs replay` feeds a recording through the same class.
What the pipeline cannot decide alone (the governor, the stimulator) comes after it: the `Decision`
carries the targets and the requested intensities, and a fault (kind, message) when one must be raised.

Times: the decision clock is host monotonic. A force sample brings its device time (unwrapped µs counter,
used by the filter and the phase estimator: free of transport jitter), its mapped host time and its host
arrival time; the decision time is when the loop ran it. The phase is asked for the decision time expressed
in device time: t_device + (t_decision - t_host_mapped).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from alfs.errors import ConfigError
from alfs.session.emg_stage import NO_PULSES, EmgStage, PulseTrain
from alfs.session.faults import NO_FAULTS, FaultInjector, InjectedFault
from alfs.session.forces import ForceStage
from alfs.session.fusion import VoluntaryProfile, fuse
from alfs.session.phase import PhaseEstimate, PhaseEstimator

NAN = float("nan")


@dataclass(frozen=True, slots=True)
class Decision:
    """One tick's record (what the recorder stores under pipeline/, what the view shows).

    Attributes
    ----------
    tick : int
        Tick number from 0.
    t_decision_s, rx_host_s, t_host_s : float
        Decision time, the sample's host arrival time and its mapped device time (host monotonic s).
    t_device_s : float
        The sample's device time, s.
    seq : int
        The tangential sample's sequence number.
    tangential_n, radial_n, moment_nm : float
        Filtered forces and moment.
    tangential_raw_n, radial_raw_n : float
        The calibrated forces before the filter.
    phase_pct, confidence, period_s : float
    phase_state, phase_event : str
    in_push : bool
        The moment is above the push threshold (provisional).
    required, voluntary, target : tuple of float
        Per muscle (`muscles` order): the controller's required activation (NaN without a phase), the
        voluntary activation (NaN without EMG), the fused target.
    requested : tuple of float
        What the mapper asks of each stimulation channel (profile order; current mA or pulse width µs),
        before the governor.
    gated : str
        "" or why every target is 0.
    emg_bad : tuple of str
    emg_samples : int
        EMG samples processed before this tick (replay feeds them in the same order).
    fault_kind, fault_message : str
        "" or the fault this tick raises (stale_force, force_invalid, stale_emg, emg_flat, controller_error...).
    controller_flags : str
        The control tick's flags, comma separated ("" = none).
    """

    tick: int
    t_decision_s: float
    rx_host_s: float
    t_host_s: float
    t_device_s: float
    seq: int
    tangential_n: float
    radial_n: float
    moment_nm: float
    tangential_raw_n: float
    radial_raw_n: float
    phase_pct: float
    confidence: float
    period_s: float
    phase_state: str
    phase_event: str
    in_push: bool
    required: tuple
    voluntary: tuple
    target: tuple
    requested: tuple
    gated: str
    emg_bad: tuple
    emg_samples: int
    fault_kind: str
    fault_message: str
    controller_flags: str


@dataclass(frozen=True, slots=True)
class Fault:
    """A fault the pipeline raises outside a tick (stale inputs seen by `check`)."""

    kind: str
    message: str
    t_s: float


class Pipeline:
    """Force + EMG -> decisions (module docstring).

    Parameters
    ----------
    forces : ForceStage
    phase : PhaseEstimator
    tick : object with ``tick(phase_pct, radial_force_n, tangential_force_n)`` (alfs.control.precompute.OnlineTick)
    muscles : sequence of str
        The tick's muscle order.
    stimulated : set of str
        Muscles with a stimulation channel (EMG trouble elsewhere does not matter).
    mapper : callable(targets: dict muscle -> activation) -> tuple of float
        Activations to requested channel intensities (the stimulation profile's mapping).
    emg : EmgStage or None
    emg_muscles : dict muscle -> channel index into the EMG stream
    fusion, assist_gain, emg_policy, min_confidence : see alfs.session.settings
    force_stale_s, emg_stale_s : float
    injector : FaultInjector
    voluntary_mode : {"phase_profile", "instant"}
        How fusion gets the voluntary activation at the target phase: from the profile learnt over the last
        cycles (`alfs.session.fusion.VoluntaryProfile`, default) or the envelope now ("instant").
    envelope_lag_s : float
        Delay of the causal EMG envelope (files each envelope value under the phase it was produced at).
    reference_force_n : (phase_pct (n,), forces (n, 2) radial, tangential), optional
        The tables' reference pushrim forces, for the aligned force correction.
    force_correction : {"aligned", "raw"}
        What the control tick gets as the measured force. The tick corrects its torques by J^T (f - f_ref) at
        the phase it is asked for, which is `lead` ahead; the filtered force is from (lead + its age + the
        filter's delay) before that phase. "aligned" (default) passes f_ref(target phase) + (f - f_ref(phase
        of the force)): the person's deviation from the reference, carried to the target phase, not the
        change of the reference force over those ~150 ms. "raw" passes f as it is.
    """

    def __init__(self, forces: ForceStage, phase: PhaseEstimator, tick, muscles, stimulated, mapper,
                 emg: EmgStage | None = None, emg_muscles: dict | None = None, *, fusion: str = "full",
                 assist_gain: float = 1.0, emg_policy: str = "fault", min_confidence: float = 0.5,
                 force_stale_s: float = 0.1, emg_stale_s: float = 0.25,
                 injector: FaultInjector = NO_FAULTS, voluntary_mode: str = "phase_profile",
                 envelope_lag_s: float = 0.0, reference_force_n=None, force_correction: str = "aligned"):
        self.forces = forces
        self.phase = phase
        self.tick_fn = tick
        self.muscles = tuple(muscles)
        self.stimulated = frozenset(stimulated)
        unknown = self.stimulated - set(self.muscles)
        if unknown:
            raise ConfigError(f"pipeline: stimulated muscle(s) {sorted(unknown)} not among the controller's "
                              f"{list(self.muscles)}")
        self.mapper = mapper
        self.emg = emg
        self.emg_muscles = dict(emg_muscles or {})
        if fusion == "assist_as_needed" and emg is None:
            raise ConfigError("pipeline: fusion 'assist_as_needed' needs the EMG stage")
        self.fusion = fusion
        self.assist_gain = float(assist_gain)
        self.emg_policy = emg_policy
        self.min_confidence = float(min_confidence)
        self.force_stale_s = float(force_stale_s)
        self.emg_stale_s = float(emg_stale_s)
        self.injector = injector
        if voluntary_mode not in ("phase_profile", "instant"):
            raise ConfigError(f"pipeline: voluntary_mode {voluntary_mode!r}, expected 'phase_profile' or 'instant'")
        self.voluntary_mode = voluntary_mode
        self.envelope_lag_s = float(envelope_lag_s)
        self.profile = VoluntaryProfile(len(self.muscles))
        if force_correction not in ("aligned", "raw"):
            raise ConfigError(f"pipeline: force_correction {force_correction!r}, expected 'aligned' or 'raw'")
        self.force_correction = force_correction if reference_force_n is not None else "raw"
        if reference_force_n is not None:
            ph, f = reference_force_n
            f = np.asarray(f, float)
            n = len(f)
            if not np.allclose(np.asarray(ph, float), np.arange(n) * (100.0 / n), atol=1e-9):
                raise ConfigError("pipeline: reference forces must be on a uniform phase grid from 0 %")
            self._ref_n = n
            self._ref_r = f[:, 0].tolist() + [float(f[0, 0])]      # wrap-around sample at 100 %
            self._ref_t = f[:, 1].tolist() + [float(f[0, 1])]
        self.n_ticks = 0
        self.last_force_rx_s = [None, None]
        self.last_emg_rx_s = None
        self.emg_state = emg.state() if emg is not None else None
        self.envelope_now = (NAN,) * len(self.muscles)
        self.last: Decision | None = None

    # -- inputs ----------------------------------------------------------------------------------
    def on_emg(self, samples_v, t_s, rx_host_s: float, pulses: PulseTrain = NO_PULSES):
        """One EMG chunk (raw V, host times per sample, host arrival time). Returns the EmgState.

        A chunk with NaN/inf raises ConfigError (the caller faults: the amplifier sends garbage).
        """
        if self.emg is None:
            return None
        inj = self.injector.check("emg", rx_host_s)
        if inj is not None:
            samples_v = np.full(np.shape(samples_v), inj.value)
        self.emg_state = self.emg.step(samples_v, t_s, pulses)
        self.last_emg_rx_s = rx_host_s
        return self.emg_state

    def on_emg_batch(self, chunks, pulses: PulseTrain = NO_PULSES):
        """Several EMG chunks processed as one block (the loop batches ~40 ms: the per-call cost of the filters
        dominates at 20 samples). `chunks`: sequence of (samples_v, t_s, rx_host_s). The result is the one of
        feeding them one by one (block-independent filters), except where blanking's normalisation rounds
        differently, which is why the recording keeps the batches (session/emg_batches) and replay feeds the
        same ones."""
        if self.emg is None or not chunks:
            return None
        xs, ts = [], []
        for x, t, rx in chunks:
            inj = self.injector.check("emg", rx)
            xs.append(np.full(np.shape(x), inj.value) if inj is not None else x)
            ts.append(t)
        x = xs[0] if len(xs) == 1 else np.concatenate(xs)
        t = ts[0] if len(ts) == 1 else np.concatenate(ts)
        self.emg_state = self.emg.step(x, t, pulses)
        self.last_emg_rx_s = chunks[-1][2]
        return self.emg_state

    def set_offset_counts(self, offset_counts) -> None:
        """A re-tare during the session: the force stage converts with this offset from the next sample on
        (the live loop calls it at a frame boundary and records it; replay calls it at the same frame)."""
        self.forces.set_offset_counts(offset_counts)

    def set_mvc_levels(self, mvc_v) -> None:
        """Normalise the EMG by these MVC levels (V per EMG channel) from the next chunk on (an MVC step)."""
        if self.emg is None:
            raise ConfigError("pipeline: no EMG stage to set MVC levels on")
        self.emg.set_mvc_levels(mvc_v)

    def on_sample(self, chip: int, seq: int, value_counts: int, flags: int, t_device_s: float,
                  t_host_s: float, rx_host_s: float, t_decision_s: float) -> Decision | None:
        """One SAMPLE frame. Returns the Decision of the tick it caused (chip 0), a fault-only Decision
        (a TIMEOUT marker of either chip: stale_force; a SATURATED or otherwise flagged sample, a non-finite
        force: force_invalid), or None (a radial sample, or before both chips spoke).
        """
        self.last_force_rx_s[chip] = rx_host_s
        ft = self.forces.step(chip, value_counts, flags, t_device_s)
        if ft is None:
            return None
        if not ft.fault:
            inj = self.injector.check("force", t_decision_s)
            if inj is not None:
                ft = type(ft)(ft.t_device_s, inj.value, ft.radial_n, inj.value, ft.radial_raw_n,
                              inj.value * self.forces.rim_radius_m, ft.radial_age_s)
        nan6 = (NAN,) * len(self.muscles)
        if ft.fault or not (math.isfinite(ft.tangential_n) and math.isfinite(ft.radial_n)):
            msg = ft.fault or f"pushrim force not finite ({ft.tangential_n}, {ft.radial_n} N)"
            kind = (ft.fault_kind or "force_invalid") if ft.fault else "force_invalid"
            return self._record(t_decision_s, rx_host_s, t_host_s, t_device_s, seq, ft, None, nan6, nan6,
                                "", ("",) * len(self.muscles), kind, msg)
        t_now_dev = t_device_s + (t_decision_s - t_host_s)
        est = self.phase.step(ft.moment_nm, t_device_s, t_now_dev)
        required, flags_txt, fault_kind, fault_msg = nan6, "", "", ""
        if not math.isnan(est.phase_pct):
            try:
                if self.injector.check("tick", t_decision_s) is not None:
                    raise InjectedFault("injected exception inside the control tick")
                fr_n, ft_n = ft.radial_n, ft.tangential_n
                if self.force_correction == "aligned" and math.isfinite(est.period_s):
                    age = self.phase.lead_s + (t_decision_s - t_host_s) + self.forces.delay_s
                    ph_f = (est.phase_pct - 100.0 * age / est.period_s) % 100.0
                    fr_n = fr_n + self._ref(self._ref_r, est.phase_pct) - self._ref(self._ref_r, ph_f)
                    ft_n = ft_n + self._ref(self._ref_t, est.phase_pct) - self._ref(self._ref_t, ph_f)
                res = self.tick_fn.tick(est.phase_pct, fr_n, ft_n)
                required = tuple(float(a) for a in res.activation)
                if self.injector.check("controller_nan", t_decision_s) is not None:
                    required = nan6
                flags_txt = _flags_text(res)
                if not all(math.isfinite(a) for a in required):
                    raise ArithmeticError(f"the control tick returned non-finite activations {required}")
            except Exception as exc:       # any controller failure is a fault: zero, message, event
                required = nan6
                fault_kind = "controller_error"
                fault_msg = (f"controller error at phase {est.phase_pct:.1f} %: {type(exc).__name__}: {exc}")
        voluntary, emg_bad = self._voluntary(t_decision_s)
        self.envelope_now = voluntary
        if self.voluntary_mode == "phase_profile" and self.emg is not None:
            period = est.period_s
            t_emg = self.emg_state.t_last_sample_s if self.emg_state is not None else NAN
            if math.isfinite(est.phase_pct) and math.isfinite(period) and math.isfinite(t_emg):
                # the envelope now describes the muscle at (its newest sample - the envelope's delay); the
                # estimate is for (decision + lead): file it that far back in phase
                back_s = t_decision_s + self.phase.lead_s - (t_emg - self.envelope_lag_s)
                produced = est.phase_pct - 100.0 * back_s / period
                self.profile.update(produced, voluntary, [not b for b in emg_bad])
            predicted = self.profile.predict(est.phase_pct)
            emg_bad = tuple(b or ("not_ready" if (m in self.stimulated and m in self.emg_muscles
                                                  and math.isnan(v)) else "")
                            for b, v, m in zip(emg_bad, predicted, self.muscles))
            voluntary = predicted
        return self._record(t_decision_s, rx_host_s, t_host_s, t_device_s, seq, ft, est, required, voluntary,
                            flags_txt, emg_bad, fault_kind, fault_msg)

    def check(self, t_host_s: float) -> Fault | None:
        """Staleness of the inputs at host time `t_host_s` (the loop calls it when no input comes)."""
        for chip, name in ((0, "tangential"), (1, "radial")):
            last = self.last_force_rx_s[chip]
            if last is not None and t_host_s - last > self.force_stale_s:
                return Fault("stale_force", f"no {name} force sample for {1e3 * (t_host_s - last):.0f} ms "
                                            f"(limit {1e3 * self.force_stale_s:.0f} ms): is the sensor on and in "
                                            f"range?", t_host_s)
        if self.emg is not None and self.fusion == "assist_as_needed" and self.emg_policy == "fault":
            last = self.last_emg_rx_s
            if last is not None and t_host_s - last > self.emg_stale_s:
                return Fault("stale_emg", f"no EMG for {1e3 * (t_host_s - last):.0f} ms (limit "
                                          f"{1e3 * self.emg_stale_s:.0f} ms): amplifier off or LSL stream lost",
                             t_host_s)
        return None

    def _ref(self, col, phase_pct):
        """Linear interpolation of a reference column on its uniform phase grid (periodic)."""
        x = (phase_pct % 100.0) * self._ref_n / 100.0
        i = int(x)
        if i >= self._ref_n:
            i = self._ref_n - 1
        return col[i] + (x - i) * (col[i + 1] - col[i])

    # -- helpers ---------------------------------------------------------------------------------
    def _voluntary(self, t_s):
        n = len(self.muscles)
        if self.emg is None:
            return (NAN,) * n, ("",) * n
        st = self.emg_state
        stale = self.last_emg_rx_s is None or t_s - self.last_emg_rx_s > self.emg_stale_s
        vol, bad = [], []
        for m in self.muscles:
            ch = self.emg_muscles.get(m)
            if ch is None:
                vol.append(NAN)
                bad.append("no_channel" if m in self.stimulated else "")
                continue
            vol.append(float(st.activation[ch]))
            if m not in self.stimulated:
                bad.append("")
            elif stale:
                bad.append("stale")
            elif not st.ready:
                bad.append("not_ready")
            elif st.flat[ch]:
                bad.append("flat")
            else:
                bad.append("")
        return tuple(vol), tuple(bad)

    def _record(self, t_decision_s, rx_host_s, t_host_s, t_device_s, seq, ft, est: PhaseEstimate | None,
                required, voluntary, flags_txt, emg_bad, fault_kind, fault_msg):
        n = len(self.muscles)
        if est is None:
            est = PhaseEstimate(NAN, 0.0, NAN, False, 0, "unknown", "")
        if fault_kind:
            target, gated = (0.0,) * n, "fault"
        else:
            fr = fuse(required, voluntary, emg_bad, fusion=self.fusion, assist_gain=self.assist_gain,
                      policy=self.emg_policy, confidence=est.confidence, min_confidence=self.min_confidence,
                      muscles=self.muscles)
            target, gated = fr.target, fr.gated
            if fr.fault:
                fault_kind, fault_msg, gated = fr.fault_kind or "stale_emg", fr.fault, "fault"
        targets = {m: (a if m in self.stimulated else 0.0) for m, a in zip(self.muscles, target)}
        requested = tuple(self.mapper(targets))
        d = Decision(self.n_ticks, t_decision_s, rx_host_s, t_host_s, t_device_s, int(seq),
                     ft.tangential_n, ft.radial_n, ft.moment_nm, ft.tangential_raw_n, ft.radial_raw_n, est.phase_pct, est.confidence, est.period_s,
                     est.state, est.event, est.in_push, tuple(required), tuple(voluntary), tuple(target), requested, gated,
                     tuple(emg_bad), self.emg_state.samples if self.emg_state is not None else 0,
                     fault_kind, fault_msg, flags_txt)
        self.n_ticks += 1
        self.last = d
        return d


def _flags_text(res) -> str:
    """The control tick's flags (alfs.control.precompute.TickResult) as text: "activation_clipped:AD+PD",
    "cannot_pull:...", "reserve_above_threshold", "solver_fallback:cold-restart", "force_out_of_range"."""
    if not getattr(res, "flagged", False):
        return ""
    names = res.muscle_names
    out = []
    for attr in ("activation_clipped", "cannot_pull"):
        v = getattr(res, attr, ())
        if any(v):
            out.append(attr + ":" + "+".join(n for n, f in zip(names, v) if f))
    if getattr(res, "reserve_above_threshold", False):
        out.append("reserve_above_threshold")
    if getattr(res, "solver_fallback", ""):
        out.append("solver_fallback:" + res.solver_fallback)
    if getattr(res, "force_out_of_range", False):
        out.append("force_out_of_range")
    return ",".join(out)
