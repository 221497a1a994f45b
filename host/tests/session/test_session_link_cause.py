"""A stale force tells the operator the Bluetooth link dropped when the sensor link knows it did (issue 12:
the message names the fault). Before the fix the operator read "is the sensor on and in range?" though the
SensorLink had its outage (the port closed under it: a read error) in hand."""
from types import SimpleNamespace

from alfs.link.sensor_link import Outage
from alfs.session.loop import SessionLoop
from alfs.stim.faults import Fault, FaultKind

STALE = ("no radial force sample for 101 ms (limit 100 ms): is the sensor on and in range?")


class _Gov:
    def __init__(self):
        self.raised = []

    def fault(self, kind, message):
        self.raised.append((kind, message))
        return Fault(kind, message, 0.0)


class _Sink:
    def __init__(self):
        self.events = []

    def event(self, kind, code, message, source, t_s):
        self.events.append((kind, code, message))


class _Pipe:
    fusion = "off"

    def check(self, now):
        return SimpleNamespace(kind="stale_force", message=STALE)


class _Link:
    def __init__(self, outage):
        self.current_outage = outage

    def read(self, timeout_s=None):
        return None


def _step(outage):
    gov, sink = _Gov(), _Sink()
    loop = SessionLoop(_Pipe(), _Link(outage), sink, gov, None, clock=lambda: 10.0)
    loop.step(0.0)
    assert [k for k, _ in gov.raised] == [FaultKind.stale_force]
    return gov.raised[0][1], FaultKind.stale_force.message(gov.raised[0][1])


def test_a_stale_force_during_a_link_outage_says_the_bluetooth_link_dropped():
    detail, full = _step(Outage(start_host_s=9.899, reason="read failed: [Errno 5] Input/output error"))
    what = full.split("What to do:")[0]
    assert "Bluetooth link to the sensor dropped" in what and "Input/output error" in what, what
    assert "no data for 101 ms" in what and "range" in what and "battery" in what and "pairing" in what
    assert "no radial force sample for 101 ms (limit 100 ms)" in detail      # the pipeline's own figures kept
    assert "is the sensor on and in range?" not in detail


def test_without_an_outage_the_message_is_the_pipelines():
    detail, _ = _step(None)
    assert detail == STALE
