"""The sensor link's life in a recording: its events, its outages and its counters.

One implementation for ``alfs stream --record`` (:class:`alfs.recording.stream.RecordedLink`) and for
``alfs session`` (polled by the session loop every 10 ms): both recordings get the same ``link/events``,
``link/outages`` and ``link/counters`` rows (docs/recording.md).

- ``link/events``: ``lost`` when the link notices an outage (its start time and reason), ``back`` when data
  flow again; the owner adds ``open``, ``ended``, ``gave_up``, ``version_error`` itself.
- ``link/outages``: one row per outage, written once it has ended and every chip's loss is known (the link
  fills a chip's ``samples_lost`` when that chip's first frame after the outage arrives, a period after the
  data resumed), or ``complete_after_s`` after its end; so a kill -9 during a session keeps every outage that
  ended more than about a second before it. At ``close``: the ones still pending, and the one still going on
  (end NaN).
- ``link/counters``: the link's and the decoder's counters every ``counters_interval_s``.

Polling only reads the link's statistics (a list length, a few integers) and queues rows on the recorder: it
never waits on the disk, so the session loop may call it.
"""
from __future__ import annotations

import dataclasses

LINK_COUNTERS = ("opens", "reconnects", "open_failures", "bytes_read", "queue_overflows", "unmatched_replies",
                 "commands_sent")


class LinkEventTap:
    """Record what ``link`` (an ``alfs.link.SensorLink``: ``stats.outages``, ``decoder.stats``) went through.

    Parameters
    ----------
    link : SensorLink-like
    recorder : alfs.recording.writer.SessionRecorder (opened), or anything with ``link_event``, ``outage``
        and ``counters``
    counters_interval_s : float
        Period of the ``link/counters`` snapshots.
    """

    def __init__(self, link, recorder, counters_interval_s: float = 1.0, complete_after_s: float = 1.0):
        self.link = link
        self.recorder = recorder
        self.counters_interval_s = float(counters_interval_s)
        self.complete_after_s = float(complete_after_s)
        self._seen_outages = 0
        self._open_outage = None
        self._ended = []                  # outages over whose every chip's loss is not known yet
        self._next_counters = 0.0

    def poll(self, now: float, force: bool = False) -> None:
        """Record the outages begun or ended since the last poll; the counters when they are due (or ``force``)."""
        stats = getattr(self.link, "stats", None)
        if stats is None:
            return
        outages = stats.outages
        while self._seen_outages < len(outages):
            o = outages[self._seen_outages]
            self._seen_outages += 1
            if self._open_outage is not None:          # the previous one ended between two polls
                self._outage_ended(self._open_outage)
            self.recorder.link_event("lost", o.reason, o.start_host_s)
            self._open_outage = o
        o = self._open_outage
        if o is not None and o.end_host_s is not None:
            self._outage_ended(o)
        self._write_ended(now)
        if force or now >= self._next_counters:
            self._next_counters = now + self.counters_interval_s
            counters = self._counters(stats)
            if counters:
                self.recorder.counters(now, counters)

    def close(self, now: float) -> None:
        """The last poll: counters, and the outage still going on (its end NaN)."""
        self.poll(now, force=True)
        self._write_ended(now, all_of_them=True)
        if self._open_outage is not None:
            self.recorder.outage(self._open_outage)
            self._open_outage = None

    def _outage_ended(self, o) -> None:
        if o.end_host_s is None:                       # (a link never starts one before the last ended)
            self.recorder.outage(o)
            self._open_outage = None
            return
        self.recorder.link_event("back", f"data again after {o.end_host_s - o.start_host_s:.2f} s "
                                         f"({o.reopen_attempts} reopen attempts)", o.end_host_s)
        self._ended.append(o)
        self._open_outage = None

    def _write_ended(self, now: float, all_of_them: bool = False) -> None:
        """The ended outages whose losses are all known (or that ended ``complete_after_s`` ago) as rows."""
        keep = []
        for o in self._ended:
            known = all(v is not None for v in o.samples_lost)
            if known or all_of_them or now - o.end_host_s >= self.complete_after_s:
                self.recorder.outage(o)
            else:
                keep.append(o)
        self._ended = keep

    def _counters(self, stats) -> dict:
        counters = {}
        dec = getattr(self.link, "decoder", None)
        if dec is not None:
            d = dataclasses.asdict(dec.stats) if dataclasses.is_dataclass(dec.stats) else dict(vars(dec.stats))
            for k, v in d.items():
                if isinstance(v, (list, tuple)):
                    for i, x in enumerate(v):
                        counters[f"{k}_{i}"] = x
                elif isinstance(v, (int, float)):
                    counters[k] = v
        for k in LINK_COUNTERS:
            if isinstance(getattr(stats, k, None), int):
                counters["link_" + k] = getattr(stats, k)
        return counters
