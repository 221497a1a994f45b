"""The governor re-run on a recording's command times (`alfs replay`).

The live governor decides each command's governed intensities from the requested ones, its state (armed or
not), the time since arming (the start ramp), the time since the previous command (the slew limit) and the
values it governed before. All of that is in the recording: the arm and resume events carry the instant the
ramp started (one clock read, `Governor.arm`), each stim/commands row the instant the governor read its clock
for that command (under the lock that also orders the arm and fault transitions) and the state it was in, and
the device limits the governor used are an attribute (``stimulator_limits``). So a real `Governor`, with no
threads, a device that only acknowledges and a clock that returns the recorded instants, given the replayed
targets at the recorded command times, governs exactly what the session governed (tested bit for bit on the
simulated chain). With other settings (``alfs replay --lead-ms ...``) the same re-run shows what the person
would have been stimulated with.

Transitions out of ARMED (faults, disarm, pause) are taken from the commands' recorded state: they zero
everything, so their exact instant between two commands does not change any governed value. A recorded
FAULT is reproduced as a fault of the re-run governor (also one latched while DISARMED, e.g. a stale force
during the MVC step), so that the states compare equal and only an arm clears it, as live.
"""
from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field

import numpy as np

from alfs.stim.stimulator import DeviceLimits, Stimulator, StimulatorStatus, WriteAck


def limits_to_json(limits: DeviceLimits) -> str:
    """The recording's ``stimulator_limits`` attribute."""
    return json.dumps(asdict(limits), sort_keys=True)


def limits_from_json(text: str) -> DeviceLimits:
    d = json.loads(text)
    for k in ("current_ma", "pulse_width_us", "frequency_hz"):
        d[k] = tuple(float(v) for v in d[k])
    return DeviceLimits(**d)


class _Acknowledger(Stimulator):
    """A device that acknowledges whatever the governor writes (nothing is sent anywhere)."""

    def __init__(self, limits: DeviceLimits, clock):
        super().__init__()
        self.limits = limits
        self._clock = clock

    def open(self, frequency_hz, channels, timeout_s=2.0) -> None:
        pass

    def stop(self) -> None:
        pass

    def status(self) -> StimulatorStatus:
        return StimulatorStatus(True, False, None, None)

    def close(self) -> None:
        pass

    def _write(self, setpoints) -> WriteAck:
        return WriteAck(self._clock(), tuple(setpoints))

    def _simulated_reason(self) -> str:
        return "replay: a stand-in that only acknowledges (nothing is sent to any device)"


@dataclass
class GovernorReplay:
    """Governed values of the re-run, per recorded command, and how many differ from the recording."""

    governed_ma: np.ndarray
    pulse_width_us: np.ndarray
    states: list
    mismatches: dict = field(default_factory=dict)


def replay_governor(profile, limits: DeviceLimits, watchdog_s: float, commands: dict, events, targets_by_tick,
                    muscles) -> GovernorReplay:
    """Re-run the governor (module docstring).

    Parameters
    ----------
    profile : alfs.stim.profile.Profile
    limits : DeviceLimits
        The limits the session's governor used.
    commands : dict of arrays
        The stim/commands table (tick_index, t_host_s, governed_ma, pulse_width_us, state).
    events : list of dict
        events/log rows; the governor's arm and resume events are used.
    targets_by_tick : dict tick index -> tuple of activation targets (in `muscles` order)
    """
    from alfs.stim.governor import Governor, GovernorState

    now = [0.0]
    clock = lambda: now[0]                                    # noqa: E731
    gov = Governor(profile, _Acknowledger(limits, clock), watchdog_s=watchdog_s, clock=clock, threads=False,
                   install_exit_handlers=False)
    gov.open()
    timeline = [(float(e["t_host_s"]), 0, e["code"], None) for e in events
                if e.get("source") == "governor" and e["code"] in ("arm", "resume")]
    n = len(commands.get("tick_index", ()))
    timeline += [(float(commands["t_host_s"][i]), 1, "command", i) for i in range(n)]
    timeline.sort(key=lambda x: (x[0], x[1]))
    n_ch = len(gov.channels)
    cur = np.full((n, n_ch), math.nan)
    width = np.full((n, n_ch), math.nan)
    states = [""] * n
    armed, paused = GovernorState.armed, GovernorState.paused
    for t, _, what, i in timeline:
        now[0] = t
        if what == "arm":
            if gov.state in (armed, paused):     # it left ARMED (a fault) and was re-armed between commands
                gov.disarm("replay: left armed between two commands")
            gov.arm("replay")
            continue
        if what == "resume":
            if gov.state is armed:
                gov.pause()
            gov.resume()
            continue
        want = _text(commands["state"][i])
        if want == "fault" and gov.state is not GovernorState.fault:
            _replay_fault(gov)
        elif want != "armed" and gov.state is armed:
            gov.pause() if want == "paused" else gov.disarm("replay: recorded state " + want)
        k = int(commands["tick_index"][i])
        targets = targets_by_tick.get(k)
        acts = {m: float(a) for m, a in zip(muscles, targets)} if targets is not None else {}
        cmd = gov.command(acts, t)
        cur[i] = [s.current_ma for s in cmd.governed]
        width[i] = [s.pulse_width_us for s in cmd.governed]
        states[i] = cmd.state.value
    gov.close()
    rec_ma = np.asarray(commands.get("governed_ma", np.empty((0, n_ch))), float)
    rec_us = np.asarray(commands.get("pulse_width_us", np.empty((0, n_ch))), float)
    out = GovernorReplay(cur, width, states)
    if n:
        out.mismatches = {
            "governed_ma": int(np.count_nonzero(np.any(cur != rec_ma, axis=1))),
            "governed_pulse_width_us": int(np.count_nonzero(np.any(width != rec_us, axis=1))),
            "governor_state": int(sum(1 for a, b in zip(states, commands["state"]) if a != _text(b)))}
    return out


def _replay_fault(gov) -> None:
    """Latch a fault in the re-run governor without its operator messages (the session logged the real one)."""
    import logging
    from alfs.stim.faults import FaultKind
    glog = logging.getLogger("alfs.stim.governor")
    was = glog.disabled
    glog.disabled = True
    try:
        gov.fault(FaultKind.exception, "replay: the session's governor was in FAULT here (recorded state)")
    finally:
        glog.disabled = was


def _text(x) -> str:
    return x.decode() if isinstance(x, bytes) else str(x)
