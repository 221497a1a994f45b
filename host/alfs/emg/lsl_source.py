"""LslEmgSource: the EMG stream of a live session, read from Lab Streaming Layer with pylsl.

Who may feed the session (docs/emg.md, "Selecting the stream"): LSL discovery reaches every machine of the
network the config allows, and anyone's outlet may carry the name the session expects. So the stream is chosen
by **name and source id** (and host, when the session file gives one); no match is an error that lists the
streams that exist; more than one match (the same name and source id twice, an impostor or a stale copy) is
refused; the channel count, nominal rate, sample format and channel units (from the stream's XML
description) are checked before the first sample is used.

During the session a thread pulls chunks (``pull_chunk`` with ``min_samples``: by default 1, no added wait; a
consumer that processes the EMG in blocks sets :attr:`LslEmgSource.min_chunk_s`, and the thread then sleeps in
liblsl until that much signal has arrived instead of waking for every ~10 ms chunk) into a queue the session
drains with :meth:`LslEmgSource.read`. Times: the LSL clock offset (``time_correction``, refreshed
every second) and the dejitter of :mod:`alfs.emg.clock`; raw stamps are kept for the recording. Conditions
(:mod:`alfs.emg.health`: stale, flat channel, timestamps off their arrival; and here: the stream lost, another
outlet now matching the selection, the amplifier's clock reset, the queue overflowing) are reported through
:meth:`LslEmgSource.conditions`; the session maps them to faults. The inlet never reconnects by itself
(``recover=False``): a stream that goes away and comes back, possibly from another source, is a new stream.

pylsl is imported on first use, so that importing this module does not load liblsl.
"""
from __future__ import annotations

import collections
import logging
import threading
import time
from dataclasses import dataclass

import numpy as np

from alfs.emg.clock import Dejitter
from alfs.emg.health import EmgCondition, EmgHealth, EmgHealthMonitor
from alfs.emg.units import volts_per_unit
from alfs.errors import ConfigError, EmgStreamError

log = logging.getLogger(__name__)

_FORMATS = {1: "float32", 2: "double64", 3: "string", 4: "int32", 5: "int16", 6: "int8", 7: "int64"}


@dataclass(frozen=True)
class EmgStreamSpec:
    """Which stream the session takes, and what it must be.

    Parameters
    ----------
    name : str
        LSL stream name.
    source_id : str
        LSL source id (the amplifier's serial number, or what its app sets). Required: a name alone can be
        taken by anyone on the network.
    hostname : str, optional
        Only an outlet on this host.
    n_channels : int
    rate_hz : float
        Nominal sampling rate.
    units : str, optional
        Unit to assume for channels whose description declares none (None: such a stream is refused).
    stream_type : str, optional
        Required LSL type (e.g. "EMG"), if given.
    """

    name: str
    source_id: str
    hostname: str | None = None
    n_channels: int = 6
    rate_hz: float = 2000.0
    units: str | None = None
    stream_type: str | None = None

    def __post_init__(self):
        if not self.name or not str(self.name).strip():
            raise ConfigError("EMG stream: a stream name is required")
        if not self.source_id or not str(self.source_id).strip():
            raise ConfigError(f"EMG stream {self.name!r}: a source id is required (a name alone can be taken by "
                              f"any outlet on the network); the error listing the streams shows their source ids")
        if int(self.n_channels) < 1:
            raise ConfigError(f"EMG stream {self.name!r}: n_channels must be >= 1, got {self.n_channels!r}")
        if not self.rate_hz or not float(self.rate_hz) > 0:
            raise ConfigError(f"EMG stream {self.name!r}: rate_hz must be a positive number of Hz")

    def describe(self) -> str:
        host = f", host {self.hostname!r}" if self.hostname else ""
        return f"{self.name!r} (source id {self.source_id!r}{host})"

    def matches(self, d: "StreamDescription") -> bool:
        return (d.name == self.name and d.source_id == self.source_id
                and (not self.hostname or d.hostname == self.hostname))


@dataclass(frozen=True)
class StreamDescription:
    """What a resolve reports about one outlet."""

    name: str
    type: str
    source_id: str
    hostname: str
    uid: str
    n_channels: int
    rate_hz: float
    channel_format: str
    created_at: float

    @classmethod
    def from_info(cls, info) -> "StreamDescription":
        return cls(info.name(), info.type(), info.source_id(), info.hostname(), info.uid(), info.channel_count(),
                   info.nominal_srate(), _FORMATS.get(info.channel_format(), str(info.channel_format())),
                   info.created_at())

    def __str__(self):
        return (f"{self.name!r} (type {self.type!r}, source id {self.source_id!r}, host {self.hostname!r}, "
                f"{self.n_channels} ch @ {self.rate_hz:g} Hz {self.channel_format}, uid {self.uid[:8]})")


@dataclass(frozen=True)
class EmgChunk:
    """One pull's samples.

    Attributes
    ----------
    samples_v : ndarray (n, channels)
        Volts (the stream's unit converted).
    lsl_time_s : ndarray (n,)
        Stamps as received (the amplifier's LSL clock).
    t_host_s : ndarray (n,)
        The same instants on the host clock (offset added, dejittered).
    rx_host_s : float
        Host time when the pull returned.
    clock_offset_s : float
        The time correction in force (host = stamp + offset, before dejitter).
    """

    samples_v: np.ndarray
    lsl_time_s: np.ndarray
    t_host_s: np.ndarray
    rx_host_s: float
    clock_offset_s: float


def check_lsl_config_file() -> None:
    """Refuse an ``LSLAPICFG`` that names no readable file, before liblsl loads.

    liblsl logs "LSLAPICFG file ... not found" and silently falls back to its default configuration, whose
    discovery reaches the whole local network (site scope): a relative path given to a program started in
    another folder did exactly that. A missing config is the user's choice; a config named but not found is
    a mistake, reported naming the variable and the path.

    Raises
    ------
    ConfigError
        ``LSLAPICFG`` is set and is not a readable file (relative paths are taken from the current folder).
    """
    import os

    path = os.environ.get("LSLAPICFG")
    if path and not os.access(os.path.abspath(path), os.R_OK):
        raise ConfigError(f"LSLAPICFG={path}: no readable LSL config there (from the folder {os.getcwd()}); "
                          f"liblsl would fall back to its network-wide default. Give an absolute path, e.g. "
                          f"LSLAPICFG=$PWD/hil_tests/lsl_loopback.cfg")


def _pylsl():
    check_lsl_config_file()
    import pylsl

    return pylsl


def list_streams(wait_s: float = 1.0) -> list[StreamDescription]:
    """Every LSL stream visible within ``wait_s``."""
    return [StreamDescription.from_info(i) for i in _pylsl().resolve_streams(wait_time=wait_s)]


def _listing(streams) -> str:
    if not streams:
        return "no LSL stream is visible at all (is the amplifier's LSL app running, and LSLAPICFG the same config " \
               "as its own?)"
    return "streams visible: " + "; ".join(str(s) for s in streams)


class LslEmgSource:
    """The session's EMG input (a thread pulling one LSL inlet).

    Parameters
    ----------
    spec : EmgStreamSpec
    resolve_timeout_s : float
        How long :meth:`open` looks for the stream.
    ambiguity_wait_s : float
        After the first answer, how long to keep listening for a second outlet with the same name.
    channel_names : sequence of str, optional
        Names for messages (the muscles of the profile's channel map); default: the stream's labels.
    health : dict, optional
        Keyword arguments of :class:`EmgHealthMonitor` (stale_after_s, flat_window_s, flat_rms_v, max_latency_s).
    max_queue_chunks : int
        Chunks held for the session; beyond, the oldest is dropped and an ``overflow`` condition raised.
    clock : callable
        Host monotonic time, s (the session's clock).
    """

    def __init__(self, spec: EmgStreamSpec, *, resolve_timeout_s: float = 5.0, ambiguity_wait_s: float = 0.5,
                 channel_names=None, health: dict | None = None, max_queue_chunks: int = 2000,
                 clock=time.monotonic, time_correction_interval_s: float = 1.0, watch_interval_s: float = 0.05,
                 dejitter_halftime_s: float = 90.0):
        self.spec = spec
        self.resolve_timeout_s = float(resolve_timeout_s)
        self.ambiguity_wait_s = float(ambiguity_wait_s)
        self._channel_names = tuple(channel_names) if channel_names else None
        self._health_kw = dict(health or {})
        self.max_queue_chunks = int(max_queue_chunks)
        self._clock = clock
        self.time_correction_interval_s = float(time_correction_interval_s)
        self.watch_interval_s = float(watch_interval_s)
        self._dejitter_halftime_s = float(dejitter_halftime_s)
        self.info: StreamDescription | None = None
        self.channel_labels: tuple = ()
        self.channel_units: tuple = ()
        self.volts_per_unit: np.ndarray | None = None
        self.others: tuple = ()             # outlets with the same name but another source id / host
        self._inlet = None
        self._resolver = None
        self._thread = None
        self._stop = threading.Event()
        self._chunks = collections.deque()
        self._conds = collections.deque()
        self._lock = threading.Lock()
        self._monitor: EmgHealthMonitor | None = None
        self._offset = 0.0
        self._lost = False
        self._seen_impostors = set()
        self.min_chunk_s = 0.0
        """Signal (s) a pull waits for before returning (0: return on the first sample). The session sets it
        to half its EMG batch: it processes the EMG in batches anyway, and ~100 pulls a second cost the
        process ~2 % of a core for nothing (bench/bench_session.py)."""
        self.stats = {"chunks": 0, "samples": 0, "dropped_chunks": 0, "time_corrections": 0}

    # -- selection ------------------------------------------------------------------------------------------
    def _resolve(self) -> tuple:
        pylsl = _pylsl()
        spec = self.spec
        found = pylsl.resolve_byprop("name", spec.name, minimum=1, timeout=self.resolve_timeout_s)
        if found:     # keep listening a little: a second outlet of the same name answers too
            more = pylsl.resolve_byprop("name", spec.name, minimum=len(found) + 1, timeout=self.ambiguity_wait_s)
            found = list(found) + list(more)
        by_uid = {}
        for info in found:
            by_uid.setdefault(info.uid(), info)
        named = [(StreamDescription.from_info(i), i) for i in by_uid.values()]
        if not named:
            raise EmgStreamError(f"EMG stream {spec.describe()}: not found within {self.resolve_timeout_s:g} s; "
                                 f"{_listing(list_streams(1.0))}")
        matching = [(d, i) for d, i in named if spec.matches(d)]
        others = tuple(d for d, _ in named if not spec.matches(d))
        if not matching:
            raise EmgStreamError(f"EMG stream {spec.describe()}: no outlet with that name has that source id"
                                 f"{' and host' if spec.hostname else ''}; outlets named {spec.name!r}: "
                                 + "; ".join(str(d) for d in others))
        if len(matching) > 1:
            raise EmgStreamError(f"EMG stream {spec.describe()}: {len(matching)} outlets match (refused: which one "
                                 f"is the amplifier?): " + "; ".join(str(d) for d, _ in matching)
                                 + ". Stop the other one, or give each a distinct source id")
        if others:
            log.warning("EMG stream %s: other outlets carry the same name (ignored): %s", spec.describe(),
                        "; ".join(str(d) for d in others))
        return matching[0][0], matching[0][1], others

    def _check(self, desc: StreamDescription, full_info) -> None:
        spec = self.spec
        where = f"EMG stream {desc}"
        if spec.stream_type and desc.type != spec.stream_type:
            raise EmgStreamError(f"{where}: type {desc.type!r}, the session expects {spec.stream_type!r}")
        if desc.n_channels != int(spec.n_channels):
            raise EmgStreamError(f"{where}: {desc.n_channels} channels, the session expects {spec.n_channels} "
                                 f"(the profile's EMG channel map)")
        if abs(desc.rate_hz - float(spec.rate_hz)) > 1e-6 * float(spec.rate_hz):
            raise EmgStreamError(f"{where}: nominal rate {desc.rate_hz:g} Hz, the session expects "
                                 f"{float(spec.rate_hz):g} Hz")
        if desc.channel_format == "string":
            raise EmgStreamError(f"{where}: a string stream, not samples")
        labels = full_info.get_channel_labels() or [None] * desc.n_channels
        units = full_info.get_channel_units() or [None] * desc.n_channels
        scale = []
        for i, u in enumerate(units):
            label = labels[i] if i < len(labels) and labels[i] else f"channel {i}"
            if not u and spec.units:
                u = spec.units
            scale.append(volts_per_unit(u, f"{where}, {label}"))
        self.channel_labels = tuple(lb or f"channel {i}" for i, lb in enumerate(labels))
        self.channel_units = tuple(u or spec.units or "" for u in units)
        self.volts_per_unit = np.asarray(scale, dtype=float)

    def open(self) -> "LslEmgSource":
        """Find the stream, check it, connect, start the reader thread.

        Raises
        ------
        EmgStreamError
            Not found (the message lists the streams that exist), ambiguous, or not what the session expects
            (channel count, rate, format, units).
        """
        if self._thread is not None:
            return self
        pylsl = _pylsl()
        desc, info, others = self._resolve()
        self.others = others
        inlet = pylsl.StreamInlet(info, max_buflen=30, recover=False, processing_flags=0)
        try:
            full = inlet.info(timeout=max(1.0, self.resolve_timeout_s))
        except Exception as exc:  # noqa: BLE001 - pylsl raises its own TimeoutError / LostError
            raise EmgStreamError(f"EMG stream {desc}: found but its description did not arrive ({exc})") from None
        self._check(desc, full)
        try:
            inlet.open_stream(timeout=max(1.0, self.resolve_timeout_s))
            self._offset = float(inlet.time_correction(timeout=max(1.0, self.resolve_timeout_s)))
        except Exception as exc:  # noqa: BLE001
            raise EmgStreamError(f"EMG stream {desc}: found but did not connect ({exc})") from None
        self.info = desc
        self._inlet = inlet
        names = self._channel_names or self.channel_labels
        self._monitor = EmgHealthMonitor(desc.n_channels, desc.rate_hz, names, f"EMG stream {desc.name!r}",
                                         **self._health_kw)
        self._monitor.start(self._clock())
        self._dejitter = Dejitter(desc.rate_hz, halftime_s=self._dejitter_halftime_s)
        self._resolver = pylsl.ContinuousResolver(prop="name", value=self.spec.name, forget_after=3.0)
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name=f"LslEmgSource({desc.name})", daemon=True)
        self._thread.start()
        log.info("EMG from %s, clock offset %.6f s", desc, self._offset)
        return self

    def close(self) -> None:
        """Stop the thread and close the inlet (idempotent)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        if self._inlet is not None:
            try:
                self._inlet.close_stream()
            except Exception:  # noqa: BLE001 - closing a lost stream can fail; nothing left to do
                pass
            self._inlet = None
        self._resolver = None

    def __enter__(self):
        return self.open()

    def __exit__(self, *exc):
        self.close()

    # -- the session's side ---------------------------------------------------------------------------------
    def read(self) -> list[EmgChunk]:
        """Every chunk received since the last call (oldest first); never blocks."""
        out = []
        pop = self._chunks.popleft
        while self._chunks:
            out.append(pop())
        return out

    def conditions(self, now_s: float | None = None) -> list[EmgCondition]:
        """Condition changes since the last call (checks staleness at ``now_s``, default: the clock)."""
        now = self._clock() if now_s is None else now_s
        if self._monitor is not None:
            with self._lock:
                for c in self._monitor.check(now):
                    self._conds.append(c)
        out = []
        while self._conds:
            out.append(self._conds.popleft())
        return out

    def health(self, now_s: float | None = None) -> EmgHealth:
        """The stream's state now (stale, flat channels, timing)."""
        if self._monitor is None:
            raise EmgStreamError("EMG source not open")
        with self._lock:
            return self._monitor.health(self._clock() if now_s is None else now_s)

    @property
    def lost(self) -> bool:
        """True once the stream was lost (the thread ended)."""
        return self._lost

    # -- the thread ----------------------------------------------------------------------------------------
    def _cond(self, kind, active, message, t):
        c = EmgCondition(kind, active, message, t)
        log.warning("%s", message) if active else log.info("%s", message)
        self._conds.append(c)

    def _run(self):
        from pylsl.util import LostError

        inlet = self._inlet
        desc = self.info
        next_tc = self._clock() + self.time_correction_interval_s
        next_watch = self._clock() + self.watch_interval_s
        scale = self.volts_per_unit
        max_n = max(64, int(desc.rate_hz))          # at most a second per pull
        while not self._stop.is_set():
            want_s = max(0.0, float(self.min_chunk_s))
            min_n = max(1, min(max_n, int(round(want_s * desc.rate_hz))))
            try:
                x, ts = inlet.pull_chunk(timeout=0.05 + 2.0 * want_s, max_samples=max_n, min_samples=min_n,
                                         as_numpy=True)
            except LostError:
                self._lost = True
                self._cond("lost", True, f"EMG stream {desc}: lost (the outlet closed or its machine went away); "
                           f"a stream that comes back is not reconnected: restart the session", self._clock())
                return
            except Exception as exc:  # noqa: BLE001 - any inlet failure ends the stream, reported
                self._lost = True
                self._cond("lost", True, f"EMG stream {desc}: reading failed ({type(exc).__name__}: {exc})",
                           self._clock())
                return
            now = self._clock()
            if now >= next_tc:
                next_tc = now + self.time_correction_interval_s
                try:
                    self._offset = float(inlet.time_correction(timeout=0.2))
                    self.stats["time_corrections"] += 1
                except Exception as exc:  # noqa: BLE001 - a missed update keeps the last offset
                    log.debug("time_correction: %s", exc)
                try:
                    if inlet.was_clock_reset():
                        self._cond("clock_reset", True, f"EMG stream {desc}: the amplifier's clock was reset "
                                   f"(its machine or app restarted): sample times are not continuous", now)
                except Exception:  # noqa: BLE001
                    pass
            if now >= next_watch:
                next_watch = now + self.watch_interval_s
                self._watch(now)
            ts = np.asarray(ts, dtype=float)
            if ts.size == 0:
                with self._lock:
                    conds = self._monitor.check(now)
                self._conds.extend(conds)
                continue
            samples = np.asarray(x, dtype=float) * scale[None, :]
            raw = ts.copy()
            t_host, disc = self._dejitter.process(raw + self._offset)
            chunk = EmgChunk(samples, raw, t_host, now, self._offset)
            with self._lock:
                conds = self._monitor.feed(samples, t_host, now, disc)
            self._conds.extend(conds)
            self.stats["chunks"] += 1
            self.stats["samples"] += ts.size
            if len(self._chunks) >= self.max_queue_chunks:
                self._chunks.popleft()
                self.stats["dropped_chunks"] += 1
                if self.stats["dropped_chunks"] == 1:
                    self._cond("overflow", True, f"EMG stream {desc}: the session is not reading the EMG fast "
                               f"enough; chunks are being dropped", now)
            self._chunks.append(chunk)

    def _watch(self, now):
        try:
            current = [StreamDescription.from_info(i) for i in self._resolver.results()]
        except Exception:  # noqa: BLE001
            return
        for d in current:
            if d.uid != self.info.uid and self.spec.matches(d) and d.uid not in self._seen_impostors:
                self._seen_impostors.add(d.uid)
                self._cond("impostor", True, f"EMG stream {self.spec.describe()}: another outlet now matches the "
                           f"selection ({d}); the session keeps reading {self.info.uid[:8]}, but someone else "
                           f"publishes the same name and source id", now)
