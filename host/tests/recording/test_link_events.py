"""LinkEventTap: an outage's row waits until every chip's loss is known (the link fills a chip's samples_lost
when that chip's first frame after the outage arrives, a period after the data resumed). Found on a fresh
clone's run: the row was written on the first frame of either chip, with the other chip's loss unknown (-1)."""
from types import SimpleNamespace

from alfs.link.sensor_link import Outage
from alfs.recording.link_events import LinkEventTap


class _Recorder:
    def __init__(self):
        self.events, self.outages, self.snapshots = [], [], []

    def link_event(self, kind, message, t_host_s=None):
        self.events.append((kind, t_host_s))

    def outage(self, o):
        self.outages.append(list(o.samples_lost))

    def counters(self, t, values):
        self.snapshots.append(t)


def _tap():
    link = SimpleNamespace(stats=SimpleNamespace(outages=[], opens=1), decoder=None)
    rec = _Recorder()
    return link, rec, LinkEventTap(link, rec, complete_after_s=1.0)


def _lost_at_10s(link, tap):
    """An outage from t = 10 s, seen by a poll at 10.1 s."""
    o = Outage(start_host_s=10.0, reason="read failed")
    link.stats.outages.append(o)
    tap.poll(10.1)
    return o


def test_the_row_waits_for_every_chips_loss():
    link, rec, tap = _tap()
    o = _lost_at_10s(link, tap)
    assert rec.events == [("lost", 10.0)] and rec.outages == []
    o.end_host_s, o.samples_lost = 10.9, [77, None]     # chip 0's first frame is back, chip 1's not yet
    tap.poll(10.91)
    assert ("back", 10.9) in rec.events and rec.outages == []
    o.samples_lost[1] = 91                               # chip 1's first frame, one period later
    tap.poll(10.93)
    assert rec.outages == [[77, 91]]
    tap.poll(12.0)
    assert rec.outages == [[77, 91]]                     # once


def test_a_chip_that_never_comes_back_does_not_hold_the_row_for_ever():
    link, rec, tap = _tap()
    o = _lost_at_10s(link, tap)
    o.end_host_s, o.samples_lost = 10.9, [77, None]
    tap.poll(11.5)
    assert rec.outages == []
    tap.poll(11.95)                                      # complete_after_s after its end
    assert rec.outages == [[77, None]]


def test_close_writes_the_pending_and_the_ongoing_ones():
    link, rec, tap = _tap()
    a = _lost_at_10s(link, tap)
    a.end_host_s, a.samples_lost = 10.5, [3, None]
    tap.poll(10.6)
    b = Outage(start_host_s=11.0, reason="y")           # a second one, still going on at the end
    link.stats.outages.append(b)
    tap.close(11.2)
    assert rec.outages == [[3, None], [None, None]]
    assert [k for k, _ in rec.events] == ["lost", "back", "lost"]
