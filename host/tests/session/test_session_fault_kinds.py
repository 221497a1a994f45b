"""Each fault the session raises names what happened: a flat EMG channel, an invalid force, a changed or lost
EMG source are their own FaultKinds, not "no fresh data" (stale_*), and every kind tells what to do."""
import math

import numpy as np
import pytest

from alfs.emg.health import EmgCondition
from alfs.errors import ConfigError
from alfs.session.loop import SessionLoop
from alfs.stim.faults import Fault, FaultKind


def test_every_kind_says_what_happened_and_what_to_do():
    for k in FaultKind:
        assert k.summary.endswith(".") and len(k.summary) > 30, k
        assert len(k.action) > 30, k
        m = k.message("detail of this one")
        assert m.startswith(k.summary) and "detail of this one." in m and m.endswith(k.action)
    # the precise kinds do not tell the operator that nothing arrived: something did, and it was wrong
    for k in (FaultKind.emg_flat, FaultKind.emg_invalid, FaultKind.emg_source_changed, FaultKind.emg_lost,
              FaultKind.force_invalid, FaultKind.emg_overflow, FaultKind.emg_clock):
        assert "No fresh" not in k.summary and "no fresh" not in k.summary, k
    assert "flat" in FaultKind.emg_flat.summary and "electrode" in FaultKind.emg_flat.action
    assert "another outlet" in FaultKind.emg_source_changed.summary
    assert "check-sensor" in FaultKind.force_invalid.action
    assert "clock" in FaultKind.emg_clock.summary and "re-arm" in FaultKind.emg_clock.action


class _Gov:
    def __init__(self):
        self.raised = []

    def fault(self, kind, message):
        self.raised.append(kind)
        return Fault(kind, message, 0.0)


class _Sink:
    def __init__(self):
        self.events = []

    def event(self, kind, code, message, source, t_s):
        self.events.append((kind, code))

    def emg(self, *a):
        pass

    def emg_batch(self, *a):
        pass

    def envelope(self, *a):
        pass


class _Pipe:
    fusion = "assist_as_needed"
    muscles = ()

    def on_emg_batch(self, batch, pulses):
        raise ConfigError("EMG chunk contains NaN or infinite samples")


class _Emg:
    def __init__(self, conds=(), chunks=()):
        self.conds, self.chunks = list(conds), list(chunks)

    def conditions(self, now):
        out, self.conds = self.conds, []
        return out

    def read(self):
        out, self.chunks = self.chunks, []
        return out


@pytest.mark.parametrize("condition, kind", [("lost", FaultKind.emg_lost),
                                             ("impostor", FaultKind.emg_source_changed),
                                             ("source_changed", FaultKind.emg_source_changed),
                                             ("clock_reset", FaultKind.emg_source_changed),
                                             ("clock_jump", FaultKind.emg_clock),
                                             ("overflow", FaultKind.emg_overflow)])
def test_emg_source_conditions_are_their_own_faults(condition, kind):
    gov, sink = _Gov(), _Sink()
    emg = _Emg([EmgCondition(condition, True, f"EMG stream: {condition}", 1.0)])
    loop = SessionLoop(_Pipe(), None, sink, gov, emg, clock=lambda: 1.0)
    loop._emg_conditions(1.0)
    assert gov.raised == [kind]
    assert ("fault", kind.value) in sink.events and ("condition", f"emg_{condition}") in sink.events


def test_a_nan_emg_chunk_is_emg_invalid():
    from alfs.emg.lsl_source import EmgChunk
    gov, sink = _Gov(), _Sink()
    x = np.full((200, 6), math.nan)
    emg = _Emg(chunks=[EmgChunk(x, np.arange(200) / 2000.0, np.arange(200) / 2000.0, 1.0, 0.0)])
    loop = SessionLoop(_Pipe(), None, sink, gov, emg, clock=lambda: 1.0)
    loop.emg_batch_samples = 100
    loop._drain_emg()
    assert gov.raised == [FaultKind.emg_invalid]


def test_a_fault_another_thread_raises_while_the_loop_raises_its_own_is_recorded():
    """The loop records its own faults (SessionLoop._fault) and the governor's event for them is skipped; a
    fault the governor's watchdog thread raises at the same moment (a sensor stall: stale_force and watchdog,
    both 100 ms) must still be recorded. It was not while a bare flag said "the loop is raising": the fault
    campaign found a zeroing at the device with no fault in the file."""
    import threading
    import types

    from alfs.session.runner import LiveSession
    from alfs.stim.governor import GovernorEvent

    sink = _Sink()
    fake = types.SimpleNamespace(loop=types.SimpleNamespace(raising=None, last_fault=""), sink=sink)
    ev = GovernorEvent(1.0, "fault", "watchdog: no command for 100 ms (limit 100 ms)")
    fake.loop.raising = threading.get_ident()          # this thread is inside Governor.fault for the loop
    LiveSession._governor_event(fake, ev)
    assert sink.events == []                           # the loop records it itself
    t = threading.Thread(target=LiveSession._governor_event, args=(fake, ev))
    t.start()
    t.join()
    assert sink.events == [("fault", "watchdog")]
    fake.loop.raising = None
    LiveSession._governor_event(fake, ev)
    assert sink.events == [("fault", "watchdog")] * 2
