"""The operator's stop key (issue 12: a host-side stop reaches zero at the device within 100 ms of the press).

Before the fix `run_operator` read the keys once per period (0.2 s in `alfs session`): q zeroed up to a period
after it was pressed. Now the key reader zeroes (`LiveSession.stop_now` -> `Governor.disarm`) in its own
thread the moment it reads the key, and the operator's loop waits on the key queue instead of sleeping, so
the session ends at once too. The reference is structural, not a wall-clock margin: the period here is 60 s,
so anything that waits for the next period cannot end within the test's 10 s join."""
import os
import threading
from types import SimpleNamespace

import alfs.session.operator as operator
from alfs.session.runner import LiveSession
from alfs.session.view import KeyReader


class FakeGovernor:
    def __init__(self):
        self.state = SimpleNamespace(value="armed")
        self.faults = ()
        self.disarms = []            # (reason, thread name)

    def disarm(self, reason):
        self.disarms.append((reason, threading.current_thread().name))
        self.state = SimpleNamespace(value="disarmed")


class FakeSession:
    stop_now = LiveSession.stop_now          # the product's code path, on a fake governor

    def __init__(self):
        self.governor = FakeGovernor()
        self.events = []
        self.sink = SimpleNamespace(event=lambda *a: self.events.append((a, len(self.governor.disarms))))
        self.clock = lambda: 5.0
        self.loop = None
        self.countdown_text = ""
        self.stopped = []

    def stop(self, reason):
        self.stopped.append((reason, threading.current_thread().name))
        return SimpleNamespace(reason=reason)

    def note(self, *a):
        pass

    def key_input_lost(self, why):
        return True


class NullScreen:
    def update(self, vm, force=False):
        pass

    def message(self, text):
        pass


def test_q_zeroes_from_the_key_thread_and_ends_without_waiting_a_period(monkeypatch):
    monkeypatch.setattr(operator, "view_model", lambda session, now: {})
    r, w = os.pipe()
    session = FakeSession()
    out = {}
    with os.fdopen(r, "r") as stream:
        keys = KeyReader(stream).__enter__()
        th = threading.Thread(target=lambda: out.update(res=operator.run_operator(
            session, NullScreen(), keys, period_s=60.0)), name="operator")
        th.start()
        os.write(w, b"q\n")
        th.join(10.0)
        alive = th.is_alive()
        os.close(w)                      # lets a still-sleeping loop see the input end (and the test end)
        th.join(120.0)
        keys.__exit__(None, None, None)
    assert not alive, "run_operator still waited for its next period after q"
    assert session.governor.disarms[0] == ("operator pressed q", "session-keys"), session.governor.disarms
    # the stop is in the recording with a time before the zero (0 disarms when it was recorded)
    (kind, code, _, source, t), disarms_then = session.events[0]
    assert (kind, code, source, t, disarms_then) == ("operator", "stop", "operator", 5.0, 0)
    assert out["res"][1] == "operator pressed q" and session.stopped[0][0] == "operator pressed q"


def test_stop_now_leaves_a_disarmed_or_faulted_governor_alone():
    s = FakeSession()
    s.governor.state = SimpleNamespace(value="fault")
    s.stop_now("operator pressed q")
    assert s.governor.disarms == [] and s.events == []
    s.governor.state = SimpleNamespace(value="paused")
    s.stop_now("operator pressed q")
    assert s.governor.disarms == [("operator pressed q", threading.current_thread().name)]
