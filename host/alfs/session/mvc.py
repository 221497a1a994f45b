"""The MVC step at session start: per muscle, "contract maximally now", the envelope's best window, the level.

The issue's "normalised by MVC levels from the profile or from an MVC step at session start". The session runs
DISARMED (nothing is stimulated); the operator asks the person to contract one muscle maximally for
`contract_s`, then to relax for `rest_s`, muscle by muscle. For each, the raw EMG of that window (every chunk the
loop received, `SessionLoop.emg_tap`) goes through the session's own envelope chain (`alfs.emg.envelope.
EmgEnvelope`, from rest) and the level is `alfs.emg.mvc_levels_from_step`: the highest mean over `window_s`
(0.5 s, Konrad 2005, The ABC of EMG), leaving out the first `window_s` after the prompt (the person's reaction
and the chain's step response: its 4th-order 6 Hz low-pass overshoots a step by ~11 %). The step is refused, with what to do, when the EMG was stale (fewer than
80 % of the samples the window should hold, or a gap over the session's `stale_ms`) or flat (raw
peak-to-peak over the window below the session's flat threshold) during a muscle's window: a level from a dead
electrode would normalise every later activation wrongly. The levels of the muscles not measured stay the
profile's.

Recorded: an event per prompt (``mvc_contract``, ``mvc_relax``, operator), one per level (``mvc_level``,
with the value and how it was found), one for the result (``mvc_step``); the table ``session/mvc_levels``
(from which EMG chunk the new levels normalised, applied by the loop at a batch boundary, so that `alfs
replay` applies them at the same sample) and the file attribute ``mvc_step`` (JSON: muscles, levels, window,
durations).
"""
from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass, field

import numpy as np

from alfs.emg.envelope import EmgEnvelope, mvc_levels_from_step
from alfs.errors import ConfigError

log = logging.getLogger(__name__)


@dataclass
class MvcStepResult:
    """Levels per muscle (V of envelope), the full level vector per EMG channel, and the details."""

    levels_v: dict
    mvc_v: tuple
    details: dict = field(default_factory=dict)


def run_mvc_step(session, muscles=None, *, contract_s: float = 3.0, rest_s: float = 2.0, window_s: float = 0.5,
                 before_contract=None, after_contract=None, sleep=time.sleep) -> MvcStepResult:
    """Run the MVC step on a started, DISARMED session (module docstring).

    Parameters
    ----------
    session : alfs.session.runner.LiveSession
    muscles : sequence of str, optional
        Muscles to measure (default: every muscle of the profile's EMG map).
    contract_s, rest_s, window_s : float
        Contraction per muscle, rest after it, averaging window of the level (s).
    before_contract, after_contract : callable(muscle), optional
        Called when the prompt to contract / relax is given (the demo drives its simulated amplifier).

    Raises
    ------
    ConfigError
        The session is armed, has no EMG, a muscle has no EMG channel, or the EMG of a muscle was stale or flat
        during its window (nothing is changed then).
    """
    s = session.settings
    loop, pipe = session.loop, session.pipeline
    if session.emg is None or pipe is None or pipe.emg is None or loop is None:
        raise ConfigError("MVC step: this session has no EMG stream (emg.enabled = false?)")
    if session.state in ("armed", "paused"):
        raise ConfigError("MVC step: stimulation is armed; the MVC step runs before arming (disarm first)")
    if not (contract_s >= 2 * window_s and window_s > 0 and rest_s >= 0):
        raise ConfigError(f"MVC step: contract_s ({contract_s:g} s) must be at least twice window_s "
                          f"({window_s:g} s)")
    chan = {c.muscle: c.channel - 1 for c in session.profile.emg.channels}
    muscles = list(muscles or [m for m in pipe.muscles if m in chan])
    missing = [m for m in muscles if m not in chan]
    if missing:
        raise ConfigError(f"MVC step: no EMG channel for {missing} in profile {session.profile.source} "
                          f"([[emg.channel]])")
    rate = float(pipe.emg.fs_hz)
    n_ch = int(pipe.emg.n_channels)
    flat_v = s.emg.flat_threshold_uv * 1e-6
    stale_s = s.emg.stale_ms / 1e3
    mvc = [float(v) for v in pipe.emg.level_v]
    levels, details = {}, {}
    say = session.out
    for m in muscles:
        ch = chan[m]
        tap = []
        say(f"MVC step: {m}: contract maximally NOW and hold for {contract_s:g} s")
        session.sink.event("operator", "mvc_contract", f"{m}: contract maximally now ({contract_s:g} s)",
                           "operator", session.clock())
        if before_contract is not None:
            before_contract(m)
        loop.emg_tap = tap
        sleep(contract_s)
        loop.emg_tap = None
        say(f"MVC step: {m}: relax")
        session.sink.event("operator", "mvc_relax", f"{m}: relax ({rest_s:g} s)", "operator", session.clock())
        if after_contract is not None:
            after_contract(m)
        level, info = _level(m, ch, tap, rate, n_ch, contract_s, window_s, flat_v, stale_s)
        levels[m], details[m] = level, info
        mvc[ch] = level
        session.sink.event("info", "mvc_level", f"{m}: MVC level {level * 1e6:.2f} uV of envelope (highest mean "
                           f"over {window_s:g} s of a {contract_s:g} s contraction; {info['samples']} samples)",
                           "session", session.clock())
        if rest_s:
            sleep(rest_s)
    loop.set_mvc_levels(mvc)
    text = ", ".join(f"{m} {v * 1e6:.2f} uV" for m, v in levels.items())
    session.sink.event("info", "mvc_step", f"MVC step done: {text}; the EMG is normalised by these levels "
                       f"from the next batch on (the others stay the profile's)", "session", session.clock())
    session.recorder.set_final_attr("mvc_step", json.dumps(
        {"muscles": muscles, "levels_v": levels, "mvc_v": mvc, "contract_s": contract_s, "rest_s": rest_s,
         "window_s": window_s, "details": details}, sort_keys=True))
    say(f"MVC step done: {text}")
    return MvcStepResult(levels, tuple(mvc), details)


def _level(m, ch, tap, rate, n_ch, contract_s, window_s, flat_v, stale_s):
    """The level of one muscle from the chunks of its window; refuses stale or flat EMG."""
    expect = contract_s * rate
    n = sum(len(x) for x, _ in tap)
    what = f"MVC step for {m} (EMG channel {ch + 1})"
    if n < 0.8 * expect:
        raise ConfigError(f"{what}: the EMG was stale: {n} samples arrived in {contract_s:g} s, about "
                          f"{expect:.0f} expected. Check the amplifier and its LSL stream, then repeat the step")
    x = np.vstack([x for x, _ in tap])
    t = np.concatenate([t for _, t in tap])
    gap = float(np.max(np.diff(t))) if len(t) > 1 else 0.0
    if gap > stale_s:
        raise ConfigError(f"{what}: the EMG was stale: no sample for {gap * 1e3:.0f} ms during the step "
                          f"(limit {stale_s * 1e3:.0f} ms). Check the amplifier and its LSL stream, then repeat")
    ptp = float(np.ptp(x[:, ch]))
    if ptp < flat_v:
        raise ConfigError(f"{what}: the channel was flat during the step ({ptp * 1e6:.3f} uV peak to peak, "
                          f"limit {flat_v * 1e6:g} uV): check that muscle's electrode and lead, then repeat")
    env = EmgEnvelope(rate, n_ch).process(x).envelope_v
    skip = int(round(window_s * rate))     # reaction time and the chain's step response (4th-order overshoot)
    level = float(mvc_levels_from_step(env[skip:, [ch]], rate, window_s, what)[0])
    return level, {"samples": int(n), "peak_to_peak_v": ptp, "envelope_max_v": float(env[:, ch].max())}
