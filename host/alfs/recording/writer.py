"""SessionRecorder: the live session's recording, written by a thread that drains a queue into HDF5 (SWMR).

Producers (the session loop, the EMG source thread, the stream command) call the append methods; they only
put a record on a queue (no disk access, no blocking). A writer thread wakes every ``flush_interval_s``
(default 0.25 s), builds what is queued into one array per table and hands it to the writer process
(:mod:`alfs.recording.writer_process`, the only code calling HDF5: a failed HDF5 write poisons the library
and can crash the process that made it, which must never be the session's), which appends it to the extendable
chunked datasets and flushes the file, so that:

* a viewer opened with :func:`alfs.recording.reader.open_recording` (SWMR) sees the data within a second;
* a kill -9 loses at most what arrived since the last flush (< 1 s) and the file still opens (SWMR keeps
  the file consistent on disk at every flush; tested with a killed child process).

Nothing fails silently (docs/recording.md, "Faults"):

* a write error (disk full, file-size limit, I/O error) ends the writer process and is reported as a
  :class:`RecorderFault` of kind ``write_error`` whose message names the file, the table and what the file
  still holds (everything up to the last flush, readable); so is the writer process dying;
* falling behind (more than ``max_queue_items`` records waiting, or no completed flush for
  ``max_flush_gap_s``) is a fault of kind ``behind``; records keep being accepted up to four times the bound,
  beyond which they are dropped and counted;
* records given after the writer stopped are counted as dropped;
* less free space on the disk than the next chunks of every table need (checked after every flush) is a fault
  of kind ``disk_full``, before anything is lost (a chunk is allocated whole, so writes into the current ones
  still succeed for seconds after the disk filled); a closing reserve (1 MiB beside the file, given back just
  before the close) lets a full disk still close the file, and the closed file is opened again before the
  recording is called closed cleanly (:mod:`alfs.recording.writer_process`).

Faults are latched (``recorder.faults``), passed to ``on_fault`` once per kind (the live session maps them to
``FaultKind.recorder_error``: zero stimulation), and written to ``events/log`` while the writer still can.
"""
from __future__ import annotations

import collections
import getpass
import itertools
import json
import logging
import os
import pickle
import platform
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from alfs import __version__
from alfs.errors import ConfigError, RecorderError
from alfs.recording.writer_process import recv, send
from alfs.recording.schema import (FORMAT, FORMAT_VERSION, LABEL_BYTES, TEXT_HEAP, UNKNOWN_FRAMES, WRITTEN_FIELD,
                                   RecordingLayout, TableSpec, frame_classes, frame_table_name)

log = logging.getLogger(__name__)

#: Rows per HDF5 chunk, per table: about a few seconds of the live session's rate, so a flush touches
#: few chunks and a chunk stays small (a chunk is read whole).
DEFAULT_CHUNK_ROWS = 1024
EMG_CHUNK_ROWS = 8192
#: Space set aside for the close (attributes, HDF5's last metadata): ample for the file's few closing attributes.
CLOSING_RESERVE_BYTES = 1 << 20
#: Free space kept beyond the next chunks before the disk counts as full.
DISK_MARGIN_BYTES = 256 << 10


@dataclass(frozen=True)
class RecorderFault:
    """A recorder failure, as reported to ``on_fault``.

    Attributes
    ----------
    kind : str
        ``write_error`` (the file could not be written; the writer stopped), ``behind`` (the writer
        did not keep up), ``bad_record`` (a record held a value its column cannot store: dropped and
        counted, the others written), ``writer_stuck`` (the writer did not end at close), ``disk_full`` (less
        free space than the next blocks need: the recording is about to fail; the writer keeps writing what
        fits).
    message : str
        For a person: the file, what failed, what the file holds, what to do.
    path : str
    t_host_s : float
        When it was detected (the recorder's clock).
    """

    kind: str
    message: str
    path: str
    t_host_s: float


@dataclass
class RecorderStats:
    """Counters of a recorder (a snapshot, from :meth:`SessionRecorder.stats`)."""

    rows_written: dict = field(default_factory=dict)
    rows_dropped: int = 0
    queue_depth: int = 0
    queue_depth_max: int = 0
    flushes: int = 0
    last_flush_host_s: float | None = None
    flush_latency_max_s: float = 0.0
    flush_gap_max_s: float = 0.0
    cycle_latencies_s: list = field(default_factory=list)
    writer_cpu_s: float = 0.0
    writer_process_cpu_s: float = 0.0
    text_bytes: int = 0


@dataclass(frozen=True)
class RecordingSummary:
    """What :meth:`SessionRecorder.close` returns."""

    path: str
    rows_written: dict
    rows_dropped: int
    faults: tuple
    duration_s: float
    closed_cleanly: bool


def software_version() -> str:
    """``alfs <version>`` plus the git commit of the checkout when there is one (``+g<hash>[-dirty]``)."""
    root = Path(__file__).resolve().parents[3]
    desc = ""
    if (root / ".git").exists():
        try:
            out = subprocess.run(["git", "-C", str(root), "describe", "--always", "--dirty", "--abbrev=12"],
                                 capture_output=True, text=True, timeout=2.0)
            if out.returncode == 0:
                desc = out.stdout.strip()
        except (OSError, subprocess.SubprocessError):
            desc = ""
    return f"alfs {__version__}" + (f"+g{desc}" if desc else "")


def _attr_text(value, what: str) -> tuple[str, str]:
    """(text, source path) of a settings attribute: a Path is read, a dict/list is JSON, a str is the text."""
    if value is None:
        return "", ""
    if isinstance(value, Path):
        try:
            return value.read_text(encoding="utf-8"), str(value)
        except (OSError, UnicodeDecodeError) as exc:
            raise ConfigError(f"recording: cannot read the {what} {value} to store it ({exc})") from None
    if isinstance(value, (dict, list)):
        return json.dumps(value, sort_keys=True, default=_json_default), ""
    if isinstance(value, str):
        return value, ""
    if hasattr(value, "to_dict"):
        return json.dumps(value.to_dict(), sort_keys=True, default=_json_default), getattr(value, "source_path", "")
    raise ConfigError(f"recording: the {what} must be a Path, a str (its text) or a dict, got {type(value).__name__}")


def _user() -> str:
    try:
        return getpass.getuser()
    except (KeyError, OSError):
        return ""


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.integer, np.floating)):
        return o.item()
    return str(o)


class _TextBatch:
    """Text bytes of one writer cycle, in heap order."""

    __slots__ = ("parts", "nbytes")

    def __init__(self):
        self.parts = []
        self.nbytes = 0

    def append(self, b: bytes) -> None:
        self.parts.append(b)
        self.nbytes += len(b)


class _Table:
    """A table open for appending: its dataset, dtype and row builder."""

    __slots__ = ("spec", "name", "ds", "dtype", "n", "names", "defaults", "text_cols", "label_cols", "bool_cols")

    def __init__(self, spec: TableSpec, ds, dtype):
        self.spec = spec
        self.name = spec.name
        self.ds = ds
        self.dtype = dtype
        self.n = 0
        self.names = frozenset(spec.names)
        self.defaults = {c.name: c.default for c in spec.columns}
        self.text_cols = tuple(c.name for c in spec.columns if c.kind == "text")
        self.label_cols = tuple(c.name for c in spec.columns if c.kind == "label")
        self.bool_cols = tuple(c.name for c in spec.columns if c.kind == "bool")


class SessionRecorder:
    """Write a session recording (docs/recording.md) from any thread, without blocking.

    Parameters
    ----------
    path : str or Path
        The HDF5 file to create (``.h5``). Refused if it exists, unless ``overwrite``.
    layout : RecordingLayout
        Channel names and sizes, fixed for the file (SWMR cannot add datasets later).
    session_file, profile, calibration, firmware_identity : Path, str, dict or None
        Stored as attributes (text, and the path they came from): the session file (TOML), the stimulation
        profile (TOML), the calibration record (JSON) and the sensor's identity (IDENTIFY fields). A Path is
        read, a str is the text itself, a dict is stored as JSON. A firmware identity not given here is taken
        from the last IDENTIFY frame recorded, at close.
    attrs : dict, optional
        More attributes (str, numbers, bools; anything else as JSON).
    flush_interval_s : float
        The writer's period: append what is queued, then flush (<= 1 s keeps the kill -9 promise).
    max_flush_gap_s : float
        No completed flush for this long is a ``behind`` fault.
    max_queue_items : int
        More records waiting than this is a ``behind`` fault.
    on_fault : callable(RecorderFault), optional
        Called once per fault kind, from the thread that detected it (keep it short; exceptions are logged).
    on_flush : callable(rows_written: dict, t_host_s: float), optional
        Called by the writer after each completed flush with the rows now on disk per table (tests, benches).
    clock : callable
        Host monotonic time, s (for stats, fault times and default event times).
    overwrite : bool
    threaded : bool
        Start the writer thread (default). False: nothing is written until the caller calls
        :meth:`service` (deterministic tests with injected time).
    swmr : bool
        SWMR mode (default). False only for the benchmark's baseline: without it a reader cannot open the
        file while it is written, and a killed writer can leave it unreadable.
    start_timeout_s : float
        How long :meth:`open` waits for the writer process to create the file.
    inject_write_error : (table, rows) or None
        Tests only: the writer process fails (ENOSPC) when ``table`` would grow beyond ``rows``.
    closing_reserve_bytes : int
        Space allocated beside the file at the start (``.<name>.closing-reserve``) and given back just before
        the close, so that a full disk can still close the file (docs/recording.md, "Faults").
    """

    def __init__(self, path, layout: RecordingLayout = RecordingLayout(), *, session_file=None, profile=None,
                 calibration=None, firmware_identity=None, attrs: dict | None = None,
                 flush_interval_s: float = 0.25, max_flush_gap_s: float = 1.0, max_queue_items: int = 20_000,
                 on_fault=None, on_flush=None, clock=time.monotonic, overwrite: bool = False,
                 threaded: bool = True, swmr: bool = True, start_timeout_s: float = 30.0,
                 inject_write_error: tuple | None = None, closing_reserve_bytes: int = CLOSING_RESERVE_BYTES):
        self.path = Path(path)
        self.layout = layout
        if not (0 < float(flush_interval_s) <= 1.0):
            raise ConfigError(f"recording: flush_interval_s must be in (0, 1] s (the file is flushed at least "
                              f"once a second), got {flush_interval_s!r}")
        if not float(max_flush_gap_s) >= float(flush_interval_s):
            raise ConfigError(f"recording: max_flush_gap_s ({max_flush_gap_s!r}) must be >= flush_interval_s")
        if int(max_queue_items) < 1:
            raise ConfigError(f"recording: max_queue_items must be positive, got {max_queue_items!r}")
        self.flush_interval_s = float(flush_interval_s)
        self.max_flush_gap_s = float(max_flush_gap_s)
        self.max_queue_items = int(max_queue_items)
        self.hard_cap_items = 4 * self.max_queue_items
        self.on_fault = on_fault
        self.on_flush = on_flush
        self._clock = clock
        self._overwrite = bool(overwrite)
        self._threaded = bool(threaded)
        self._swmr = bool(swmr)
        self.start_timeout_s = float(start_timeout_s)
        self._inject_write_error = tuple(inject_write_error) if inject_write_error else None
        if int(closing_reserve_bytes) < 0:
            raise ConfigError(f"recording: closing_reserve_bytes must be >= 0, got {closing_reserve_bytes!r}")
        self.closing_reserve_bytes = int(closing_reserve_bytes)
        self.reserve_path = self.path.with_name(f".{self.path.name}.closing-reserve")
        self._disk_need_b = 0                  # free space below this: fault disk_full (set by open)
        self._settings = {
            "session_file": _attr_text(session_file, "session file"),
            "profile": _attr_text(profile, "stimulation profile"),
            "calibration_record": _attr_text(calibration, "calibration record"),
            "firmware_identity": _attr_text(firmware_identity, "firmware identity"),
        }
        self._extra_attrs = dict(attrs or {})
        self._final_attrs = {}
        self._specs = layout.tables()
        self._frame_specs = {cls: self._specs[frame_table_name(cls)] for cls in frame_classes()
                             if frame_table_name(cls) in self._specs}
        self._frame_fields = {cls: tuple(c.name for c in spec.columns[4:]) for cls, spec in self._frame_specs.items()}
        self._frame_plain = {cls: not any(c.kind in ("text", "label", "bool") for c in spec.columns)
                             for cls, spec in self._frame_specs.items()}
        self._q = collections.deque()
        self._frame_counter = itertools.count()
        self._lock = threading.Lock()          # slow paths only: faults, drops, EMG sample count
        self._file = None
        self._tables: dict[str, _Table] = {}
        self._heap_n = 0
        self._proc = None
        self._proc_cpu0_s = 0.0
        self._reply = None
        self._pending_reader = None
        self._pending_batch = None
        self._thread = None
        self._stop = threading.Event()
        self._dead = False                     # the writer stopped (error or closed): records are dropped
        self._closed = False
        self._faults: list[RecorderFault] = []
        self._fault_kinds: set = set()
        self._stats = RecorderStats()
        self._puts = 0
        self._emg_rows = 0
        self._flushed_rows: dict = {}
        self._last_identify = None
        self._t_open = None
        self._current_table = None

    # -- lifecycle ------------------------------------------------------------------------------------------
    def open(self) -> "SessionRecorder":
        """Start the writer process, which creates the file (all tables, attributes) and switches it to SWMR;
        then start the writer thread.

        Raises
        ------
        RecorderError
            The file exists (without ``overwrite``) or cannot be created; the message names it.
        """
        if self._proc is not None:
            return self
        p = self.path
        if p.exists() and not self._overwrite:
            raise RecorderError(f"recording {p} already exists: choose another file name (a recording is "
                                f"never overwritten)")
        if p.parent and not p.parent.is_dir():
            raise RecorderError(f"recording {p}: directory {p.parent} does not exist")
        self._t_open = self._clock()
        spec = self._file_spec()
        self._disk_need_b = self._next_chunks_bytes(spec) + DISK_MARGIN_BYTES
        free_b = self.free_bytes()
        if free_b is not None and free_b < self._disk_need_b + self.closing_reserve_bytes:
            raise RecorderError(
                f"recording {p}: only {free_b / 2**20:.1f} MiB free on {p.parent}; at least "
                f"{(self._disk_need_b + self.closing_reserve_bytes) / 2**20:.1f} MiB are needed to start (the next "
                f"block of every table and the closing reserve); a session records about 20 MiB a minute. Free "
                f"disk space or record to another disk")
        self._make_reserve()
        spec["reserve_path"] = str(self.reserve_path) if self.closing_reserve_bytes else None
        env = dict(os.environ)
        pkg_root = str(Path(__file__).resolve().parents[2])
        env["PYTHONPATH"] = pkg_root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        try:
            self._proc = subprocess.Popen([sys.executable, "-m", "alfs.recording.writer_process"],
                                          stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env,
                                          start_new_session=True)
        except OSError as exc:
            self._drop_reserve()
            raise RecorderError(f"recording {p}: cannot start the writer process ({exc})") from None
        reply = self._request(("create", spec), timeout_s=self.start_timeout_s)
        if reply is None or reply[0] != "ready":
            why = reply[2] if reply is not None and reply[0] == "error" else "it did not answer"
            self._kill_proc()
            self._drop_reserve()
            raise RecorderError(f"recording {p}: cannot create the file ({why})")
        self._proc_cpu0_s = float(reply[1].get("cpu_s", 0.0))     # its start-up (imports), not writing
        self._file = True
        self._stats.last_flush_host_s = self._clock()
        self.event("info", "recording_start", f"recording to {p}", source="recorder", t_host_s=self._t_open)
        if self._threaded:
            self._thread = threading.Thread(target=self._run, name=f"SessionRecorder({p.name})", daemon=True)
            self._thread.start()
        log.info("recording to %s (SWMR, flushed every %.2f s, writer process %d)", p, self.flush_interval_s,
                 self._proc.pid)
        return self

    # -- disk space -------------------------------------------------------------------------------------------
    def free_bytes(self) -> int | None:
        """Free space for this user on the recording's file system, bytes (None: it cannot be asked)."""
        try:
            st = os.statvfs(self.path.parent if str(self.path.parent) else ".")
        except OSError:
            return None
        return int(st.f_bavail) * int(st.f_frsize)

    @staticmethod
    def _next_chunks_bytes(spec) -> int:
        """What the next flushes may have to allocate at once: one new chunk of every table and of the text heap."""
        total = 16384                                  # the text heap's chunk (writer_process._create)
        for dtype, rows, _doc, _cols in spec["tables"].values():
            total += int(np.dtype(dtype).itemsize) * int(rows)
        return total

    def _make_reserve(self) -> None:
        if not self.closing_reserve_bytes:
            return
        try:
            fd = os.open(self.reserve_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        except OSError as exc:
            raise RecorderError(f"recording {self.path}: cannot create the closing reserve {self.reserve_path} "
                                f"({exc}); the directory must be writable") from None
        try:
            try:
                os.posix_fallocate(fd, 0, self.closing_reserve_bytes)
            except OSError as exc:
                if exc.errno not in (getattr(os, "EOPNOTSUPP", 95), 22):   # a file system without fallocate
                    raise
                os.write(fd, b"\0" * self.closing_reserve_bytes)      # then blocks written out
        except OSError as exc:
            os.close(fd)
            self._drop_reserve()
            raise RecorderError(f"recording {self.path}: cannot set aside {self.closing_reserve_bytes} bytes for "
                                f"closing the file ({exc}): free disk space or record to another disk") from None
        os.close(fd)

    def _drop_reserve(self) -> None:
        try:
            self.reserve_path.unlink()
        except FileNotFoundError:
            pass
        except OSError as exc:
            log.warning("recording %s: the closing reserve %s could not be deleted (%s)", self.path,
                        self.reserve_path, exc)

    def _check_disk(self) -> None:
        """After a flush: with less free space than the next chunks need, the recording is about to fail; say so
        now (fault ``disk_full``) while the file still holds everything (the writer keeps writing what fits)."""
        if "disk_full" in self._fault_kinds:
            return
        free_b = self.free_bytes()
        if free_b is not None and free_b < self._disk_need_b:
            self._report("disk_full", f"recording {self.path}: the disk is full ({free_b / 2**20:.2f} MiB free on "
                                      f"{self.path.parent}, {self._disk_need_b / 2**20:.2f} MiB needed for the next "
                                      f"blocks): the recording is about to stop; the file holds everything up to "
                                      f"now. What to do: end this session (q); free disk space or record to "
                                      f"another disk, then start a new session")

    def _file_spec(self) -> dict:
        """Everything the writer process needs to create the file."""
        sizes = self.layout.sizes
        attrs = {
            "format": FORMAT, "format_version": FORMAT_VERSION, "software_version": software_version(),
            "created_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
            "start_host_s": float(self._t_open), "host": socket.gethostname(), "user": _user(),
            "python": platform.python_version(), "flush_interval_s": self.flush_interval_s, "swmr": self._swmr,
            "layout": json.dumps(self.layout.to_attrs()),
        }
        for key, (text, src) in self._settings.items():
            attrs[key] = text
            attrs[key + "_path"] = src
        for key, value in self._extra_attrs.items():
            if key in attrs or key in ("hdf5_version", "h5py_version"):
                raise ConfigError(f"recording: attribute {key!r} is the recorder's own; choose another name")
            if isinstance(value, (str, int, float, bool, np.integer, np.floating)):
                attrs[key] = value
            else:
                attrs[key] = json.dumps(value, sort_keys=True, default=_json_default)
        tables = {}
        for name, spec in self._specs.items():
            dtype = spec.dtype(sizes)
            rows = EMG_CHUNK_ROWS if name == "emg/samples" else DEFAULT_CHUNK_ROWS
            columns = json.dumps([{"name": c.name, "kind": c.kind, "unit": c.unit, "doc": c.doc,
                                   "shape": (sizes[c.shape] if isinstance(c.shape, str) else c.shape)}
                                  for c in spec.columns])
            tables[name] = (dtype, rows, spec.doc, columns)
            self._tables[name] = _Table(spec, None, dtype)
        return {"path": str(self.path), "overwrite": self._overwrite, "swmr": self._swmr, "attrs": attrs,
                "tables": tables, "text_heap": TEXT_HEAP, "inject_write_error": self._inject_write_error}

    # -- the writer process's channel -----------------------------------------------------------------------
    def _request(self, msg, timeout_s: float):
        """Send one message to the writer process and wait for its answer (None: no answer in time)."""
        proc = self._proc
        try:
            send(proc.stdin, msg)
        except (OSError, ValueError):
            return ("error", self._current_table or "(pipe)", self._proc_died())
        self._reply = None
        done = threading.Event()

        def read():
            try:
                self._reply = recv(proc.stdout)
            except (EOFError, OSError, ValueError, pickle.UnpicklingError):
                self._reply = ("error", self._current_table or "(pipe)", self._proc_died())
            done.set()

        reader = threading.Thread(target=read, daemon=True)
        reader.start()
        if not done.wait(timeout_s):
            self._pending_reader = (reader, done)
            return None
        return self._reply

    def _wait_pending(self, timeout_s: float):
        reader, done = self._pending_reader
        if not done.wait(timeout_s):
            return None
        self._pending_reader = None
        return self._reply

    def _proc_died(self) -> str:
        proc = self._proc
        try:
            rc = proc.wait(2.0)
        except subprocess.TimeoutExpired:
            return "the writer process stopped answering"
        if rc is not None and rc < 0:
            return f"the writer process was killed by signal {-rc}"
        return f"the writer process ended (exit code {rc})"

    def _kill_proc(self):
        proc, self._proc = self._proc, None
        if proc is None:
            return
        for s in (proc.stdin, proc.stdout):
            try:
                s.close()
            except OSError:
                pass
        try:
            proc.wait(5.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5.0)

    def close(self) -> RecordingSummary:
        """Write what is queued, flush, close the file; then mark it closed cleanly (idempotent).

        Returns
        -------
        RecordingSummary
            Rows written per table, rows dropped, faults. Never raises for a write failure (that is a fault,
            already reported); see ``summary.faults``.
        """
        if self._closed:
            return self._summary(False)
        self._closed = True
        if self._file is None:
            self._kill_proc()
            return self._summary(False)
        now = self._clock()
        self.event("info", "recording_end", f"recording closed normally ({len(self._faults)} recorder fault(s) "
                   f"before); counts in the file's rows_written attribute", source="recorder", t_host_s=now)
        if self._thread is not None:
            self._stop.set()
            self._thread.join(timeout=max(10.0, 4 * self.max_flush_gap_s))
            if self._thread.is_alive():
                self._report("writer_stuck", f"recording {self.path}: the writer did not finish within 10 s at close "
                             f"(disk not answering?); the file holds what was flushed before")
                self._dead = True
                self._file = None
                self._drop_reserve()
                return self._summary(False)
            self._thread = None
        elif not self._dead:
            self.service()
        clean = False
        if not self._dead and self._pending_reader is not None:      # a flush still on its way back
            reply = self._wait_pending(max(10.0, 4 * self.max_flush_gap_s))
            if reply is not None:
                self._accept(reply, self._pending_batch)
        if not self._dead and self._proc is not None and self._pending_reader is None:
            s = self.stats()
            final = {"closed_cleanly": True, "end_host_s": float(self._clock()),
                     "rows_written": json.dumps(s.rows_written, sort_keys=True), "rows_dropped": int(s.rows_dropped),
                     "recorder_faults": json.dumps([fa.message for fa in self._faults])}
            if self._last_identify is not None:
                final["firmware_identity"] = json.dumps(self._last_identify, sort_keys=True)
                final["firmware_identity_path"] = "sensor/identify (last IDENTIFY frame)"
            for key, value in self._final_attrs.items():
                final.setdefault(key, value)
            reply = self._request(("close", final), timeout_s=max(10.0, 4 * self.max_flush_gap_s))
            if reply is not None and reply[0] == "closed":
                clean = bool(reply[1])
                if not reply[1]:
                    self._report("write_error", f"recording {self.path}: closing the file failed ({reply[2]}). "
                                                f"Free disk space and keep the file: what was flushed before is in "
                                                f"it (docs/recording.md, \"Faults\")")
            elif reply is not None and reply[0] == "error":
                self._write_failed(reply[1], reply[2], 0)
            else:
                self._report("writer_stuck", f"recording {self.path}: the writer process did not close the file "
                                             f"within 10 s; it holds what was flushed before")
        elif not self._dead and self._pending_reader is not None:
            self._report("writer_stuck", f"recording {self.path}: the writer process did not finish its last flush "
                                         f"within 10 s; the file holds what was flushed before")
        self._dead = True
        self._file = None
        self._kill_proc()
        self._drop_reserve()
        return self._summary(clean)

    def _summary(self, clean: bool) -> RecordingSummary:
        s = self.stats()
        dur = (self._clock() - self._t_open) if self._t_open is not None else 0.0
        return RecordingSummary(str(self.path), dict(s.rows_written), s.rows_dropped, tuple(self._faults), dur, clean)

    def __enter__(self):
        return self.open()

    def __exit__(self, *exc):
        self.close()

    # -- state ----------------------------------------------------------------------------------------------
    @property
    def faults(self) -> tuple:
        """Faults so far (latched), oldest first."""
        return tuple(self._faults)

    @property
    def fault(self) -> RecorderFault | None:
        """The first fault, or None."""
        return self._faults[0] if self._faults else None

    def check(self) -> None:
        """Raise RecorderError with the first fault's message, if any."""
        if self._faults:
            raise RecorderError(self._faults[0].message)

    def stats(self) -> RecorderStats:
        """A snapshot of the counters."""
        st = self._stats
        return RecorderStats(rows_written={n: t.n for n, t in self._tables.items()}, rows_dropped=st.rows_dropped,
                             queue_depth=len(self._q), queue_depth_max=st.queue_depth_max, flushes=st.flushes,
                             last_flush_host_s=st.last_flush_host_s, flush_latency_max_s=st.flush_latency_max_s,
                             flush_gap_max_s=st.flush_gap_max_s, cycle_latencies_s=list(st.cycle_latencies_s),
                             writer_cpu_s=st.writer_cpu_s, writer_process_cpu_s=st.writer_process_cpu_s,
                             text_bytes=self._heap_n)

    @property
    def tables(self) -> dict:
        """{name: TableSpec} of this recording."""
        return dict(self._specs)

    # -- producers ------------------------------------------------------------------------------------------
    def _put(self, item) -> None:
        if self._dead:
            self._drop(1)
            return
        q = self._q
        n = len(q)
        if n >= self.hard_cap_items:
            self._drop(1)
            self._behind(n)
            return
        q.append(item)
        n += 1
        if n > self.max_queue_items:
            self._behind(n)
        self._puts += 1
        if not (self._puts & 15) and self._t_open is not None and "behind" not in self._fault_kinds:
            last = self._stats.last_flush_host_s
            if last is not None and self._clock() - last > self.max_flush_gap_s:
                self._behind(n)

    def _drop(self, n):
        with self._lock:
            self._stats.rows_dropped += n

    def _behind(self, n):
        if "behind" in self._fault_kinds:
            return
        last = self._stats.last_flush_host_s
        age = self._clock() - last if last is not None else float("nan")
        self._report("behind", f"recording {self.path}: the writer is falling behind ({n} records waiting, bound "
                               f"{self.max_queue_items}; last flush {age:.1f} s ago, promise: <= "
                               f"{self.max_flush_gap_s:g} s): the disk is too slow or the machine overloaded; "
                               f"what was flushed is in the file")

    def set_final_attr(self, key: str, value) -> None:
        """A file attribute known only during the session (e.g. an MVC step's levels), written at close."""
        self._final_attrs[str(key)] = value

    def append(self, table: str, **values) -> None:
        """Queue one row of ``table`` (columns by name; missing ones get NaN / -1 / '' / False).

        Raises
        ------
        ConfigError
            An unknown table or column (a programming error, raised in the caller's thread).
        """
        t = self._tables.get(table)
        if t is None:
            self._unknown_table(table)
        extra = values.keys() - t.names
        if extra:
            raise ConfigError(f"recording: table {table} has no column(s) {sorted(extra)}; it has {sorted(t.names)}")
        self._put((t, 0, values))

    def append_columns(self, table: str, **columns) -> None:
        """Queue many rows of ``table`` at once: each column an array of the same length (a bulk append)."""
        t = self._tables.get(table)
        if t is None:
            self._unknown_table(table)
        extra = columns.keys() - t.names
        if extra:
            raise ConfigError(f"recording: table {table} has no column(s) {sorted(extra)}; it has {sorted(t.names)}")
        if t.text_cols and set(t.text_cols) & columns.keys():
            raise ConfigError(f"recording: text columns of {table} are appended row by row (append)")
        lengths = {k: len(v) for k, v in columns.items()}
        if len(set(lengths.values())) > 1:
            raise ConfigError(f"recording: columns of different lengths for {table}: {lengths}")
        n = next(iter(lengths.values()), 0)
        if n:
            self._put((t, 1, (n, columns)))

    def _unknown_table(self, table):
        raise ConfigError(f"recording: no table {table!r} in this recording (tables: {sorted(self._tables)}; "
                          f"EMG and stim tables exist only when the layout has EMG / stimulation channels)")

    def sensor_frame(self, rx) -> None:
        """Queue one received sensor frame (an ``alfs.link.Received``): every field, arrival and device times."""
        f = rx.frame
        cls = type(f)
        t_host = rx.t_host_s if rx.t_host_s is not None else np.nan
        t_dev = rx.t_device_us if rx.t_device_us is not None else -1
        idx = next(self._frame_counter)
        names = self._frame_fields.get(cls)
        if names is None:
            t = self._tables[UNKNOWN_FRAMES.name]
            self._put((t, 0, {"frame_index": idx, "rx_host_s": rx.rx_host_s, "t_host_s": t_host,
                              "t_device_us": t_dev, "frame_type": cls.__name__[:LABEL_BYTES],
                              "frame_repr": repr(f)}))
            return
        if cls.__name__ == "IdentifyFrame":
            self._last_identify = {n: getattr(f, n) for n in names}
        t = self._tables[self._frame_specs[cls].name]
        if self._frame_plain[cls]:
            self._put((t, 2, (idx, rx.rx_host_s, t_host, t_dev) + tuple(getattr(f, n) for n in names) + (1,)))
        else:
            row = {n: getattr(f, n) for n in names}
            row.update(frame_index=idx, rx_host_s=rx.rx_host_s, t_host_s=t_host, t_device_us=t_dev)
            self._put((t, 0, row))

    def link_event(self, kind: str, message: str, t_host_s: float | None = None) -> None:
        """Queue a link event (open, lost, back, gave_up, version_error, note...)."""
        self.append("link/events", t_host_s=self._clock() if t_host_s is None else t_host_s, kind=kind,
                    message=message)

    def outage(self, outage) -> None:
        """Queue one link outage (an ``alfs.link.Outage``; its end may still be None)."""
        lost = [(-1 if v is None else int(v)) for v in outage.samples_lost]
        gap = [(np.nan if v is None else float(v)) for v in outage.device_gap_s]
        self.append("link/outages", start_host_s=outage.start_host_s,
                    end_host_s=np.nan if outage.end_host_s is None else outage.end_host_s,
                    reopen_attempts=outage.reopen_attempts, samples_lost=lost, device_gap_s=gap,
                    reason=outage.reason)

    def counters(self, t_host_s: float, values: dict) -> None:
        """Queue a snapshot of named counters (link/decoder statistics)."""
        names = list(values)
        if names:
            self.append_columns("link/counters", t_host_s=np.full(len(names), float(t_host_s)),
                                counter=np.array([str(n)[:LABEL_BYTES] for n in names], dtype=f"S{LABEL_BYTES}"),
                                count=np.array([int(values[n]) for n in names], dtype=np.int64))

    def emg_chunk(self, samples_v, lsl_time_s, t_host_s, rx_host_s: float, clock_offset_s: float) -> None:
        """Queue one EMG chunk: samples (n, channels) in volts, their LSL and host times, the chunk's arrival.

        Raises
        ------
        ConfigError
            The chunk has not the layout's channel count, or the times not one per sample.
        """
        x = np.asarray(samples_v)
        n_ch = len(self.layout.emg_channels)
        if x.ndim != 2 or x.shape[1] != n_ch:
            raise ConfigError(f"recording: EMG chunk of shape {x.shape}, the recording has {n_ch} EMG channels")
        n = x.shape[0]
        if len(lsl_time_s) != n or len(t_host_s) != n:
            raise ConfigError(f"recording: EMG chunk of {n} samples with {len(lsl_time_s)} LSL and "
                              f"{len(t_host_s)} host times")
        if n == 0:
            return
        with self._lock:
            first = self._emg_rows
            self._emg_rows += n
        self.append_columns("emg/samples", lsl_time_s=lsl_time_s, t_host_s=t_host_s, samples_v=x)
        self.append("emg/chunks", rx_host_s=rx_host_s, first_sample=first, n_samples=n,
                    clock_offset_s=clock_offset_s)

    def event(self, kind: str, code: str, message: str, *, source: str = "session",
              t_host_s: float | None = None) -> None:
        """Queue an event: a fault, an operator action, a condition, a notice, with its reason (``message``)."""
        self.append("events/log", t_host_s=self._clock() if t_host_s is None else t_host_s, kind=kind, code=code,
                    source=source, message=message)

    # -- the writer -----------------------------------------------------------------------------------------
    def _report(self, kind: str, message: str) -> None:
        with self._lock:
            if kind in self._fault_kinds:
                return
            self._fault_kinds.add(kind)
            fault = RecorderFault(kind, message, str(self.path), self._clock())
            self._faults.append(fault)
        log.error("%s", message)
        if not self._dead and kind != "write_error":
            self._q.append((self._tables["events/log"], 0, {"t_host_s": fault.t_host_s, "kind": "recorder",
                                                            "code": kind, "source": "recorder",
                                                            "message": message}))
        if self.on_fault is not None:
            try:
                self.on_fault(fault)
            except Exception:  # noqa: BLE001 - the callback's failure must not stop the recorder
                log.exception("recording %s: the on_fault callback raised", self.path)

    def _run(self):
        st = self._stats
        next_t = time.monotonic()
        while True:
            next_t += self.flush_interval_s
            stopping = self._stop.wait(max(0.0, next_t - time.monotonic()))
            if self._dead:
                break
            self.service()
            st.writer_cpu_s = time.thread_time()
            if stopping and not self._q and self._pending_reader is None:
                break
            if time.monotonic() > next_t + self.flush_interval_s:
                next_t = time.monotonic()      # overrun: restart the cadence from now
        st.writer_cpu_s = time.thread_time()

    def service(self) -> int:
        """One writer cycle: build what is queued into one array per table, hand it to the writer process,
        wait until it is appended and flushed. Returns the rows written.

        The writer thread calls it every ``flush_interval_s``; with ``threaded=False`` the caller does. A write
        error becomes a ``write_error`` fault (the writer process ends; the file keeps what was flushed before).
        """
        if self._dead or self._file is None:
            return 0
        st = self._stats
        if self._pending_reader is not None:        # the previous cycle's flush has not come back yet
            reply = self._wait_pending(self.max_flush_gap_s)
            if reply is None:
                self._behind(len(self._q))
                return 0
            if not self._accept(reply, self._pending_batch):
                return 0
        t0 = self._clock()
        q = self._q
        st.queue_depth_max = max(st.queue_depth_max, len(q))
        batches: dict = {}
        pop = q.popleft
        for _ in range(len(q)):
            t, kind, payload = pop()
            b = batches.get(t)
            if b is None:
                b = batches[t] = []
            b.append((kind, payload))
        texts = _TextBatch()
        arrays = {}
        sizes = {}
        for t, items in batches.items():
            self._current_table = t.name
            arr = self._build_checked(t, items, texts)
            if arr.shape[0]:
                arrays[t.name] = arr
                sizes[t.name] = arr.shape[0]
        text = b"".join(texts.parts)
        self._heap_n += len(text)
        self._pending_batch = (sizes, t0)
        reply = self._request(("batch", arrays, text), timeout_s=self.max_flush_gap_s)
        if reply is None:
            self._behind(len(q))
            return 0
        return self._accept(reply, self._pending_batch)

    def _accept(self, reply, batch) -> int:
        """Account the writer process's answer to a batch; returns the rows it wrote (0 on an error)."""
        sizes, t0 = batch
        self._pending_batch = None
        st = self._stats
        if reply[0] == "error":
            self._write_failed(reply[1], reply[2], sum(sizes.values()))
            return 0
        _, rows, _heap_n, child_cpu_s, write_s = reply
        for name, n in rows.items():
            if name in self._tables:
                self._tables[name].n = n
        t1 = self._clock()
        st.flushes += 1
        st.flush_latency_max_s = max(st.flush_latency_max_s, write_s)
        st.writer_process_cpu_s = child_cpu_s - self._proc_cpu0_s
        if st.last_flush_host_s is not None:
            st.flush_gap_max_s = max(st.flush_gap_max_s, t1 - st.last_flush_host_s)
            if t1 - st.last_flush_host_s > self.max_flush_gap_s:
                self._behind(len(self._q))
        st.last_flush_host_s = t1
        self._flushed_rows = dict(rows)
        self._check_disk()
        st.cycle_latencies_s.append(t1 - t0)
        if len(st.cycle_latencies_s) > 100_000:
            del st.cycle_latencies_s[:50_000]
        if self.on_flush is not None:
            try:
                self.on_flush(dict(rows), t1)
            except Exception:  # noqa: BLE001
                log.exception("recording %s: the on_flush callback raised", self.path)
        return sum(sizes.values())

    def _build_checked(self, t: _Table, items, texts) -> np.ndarray:
        """:meth:`_build`, and if a row holds a value its column cannot store (a caller's bug), the rows one by
        one: the bad ones are dropped, counted and reported (fault ``bad_record``), the others written."""
        mark = (len(texts.parts), texts.nbytes)
        try:
            return self._build(t, items, texts)
        except (ValueError, TypeError, OverflowError):
            pass
        del texts.parts[mark[0]:]
        texts.nbytes = mark[1]
        good = []
        for item in items:
            m = (len(texts.parts), texts.nbytes)
            try:
                good.append(self._build(t, [item], texts))
            except (ValueError, TypeError, OverflowError) as exc:
                del texts.parts[m[0]:]
                texts.nbytes = m[1]
                self._drop(item[1][0] if item[0] == 1 else 1)
                shown = repr(item[1])
                self._report("bad_record", f"recording {self.path}: a record for {t.name} cannot be stored "
                                           f"({type(exc).__name__}: {exc}): {shown[:300]}; dropped and counted "
                                           f"(the caller passed a value its column cannot hold)")
        return np.concatenate(good) if good else np.empty(0, dtype=t.dtype)

    def _build(self, t: _Table, items, texts) -> np.ndarray:
        """Structured array of the queued rows of one table (text columns go to ``texts``, the heap)."""
        n = sum(p[0] if k == 1 else 1 for k, p in items)
        if all(k != 1 for k, _ in items):
            names = t.spec.names
            rows = [p if k == 2 else self._row_tuple(t, p, names, texts) for k, p in items]
            return np.array(rows, dtype=t.dtype)
        arr = np.empty(n, dtype=t.dtype)
        i = 0
        for k, p in items:
            if k == 1:
                m, cols = p
                block = arr[i:i + m]
                for c in t.spec.columns:
                    if c.name in cols:
                        block[c.name] = cols[c.name]
                    elif c.kind != "text":
                        block[c.name] = c.default
                    else:
                        block[c.name + "_offset"] = -1
                        block[c.name + "_nbytes"] = 0
                block[WRITTEN_FIELD] = 1
                i += m
            else:
                row = p if k == 2 else self._row_tuple(t, p, t.spec.names, texts)
                arr[i] = row
                i += 1
        return arr

    def _row_tuple(self, t: _Table, values: dict, names, texts) -> tuple:
        out = []
        d = t.defaults
        for name in names:
            v = values.get(name, d[name])
            if name in t.text_cols:
                b = str(v).encode("utf-8")
                if b:
                    out += [self._heap_n + texts.nbytes, len(b)]
                    texts.append(b)
                else:
                    out += [-1, 0]
                continue
            if name in t.label_cols:
                v = str(v).encode("ascii", "replace")[:LABEL_BYTES]
            elif name in t.bool_cols:
                v = 1 if v else 0
            out.append(v)
        out.append(1)
        return tuple(out)

    def _write_failed(self, table, message, n_rows_lost):
        self._dead = True
        st = self._stats
        rows = sum(self._flushed_rows.values())
        since = ((st.last_flush_host_s - self._t_open) if st.last_flush_host_s is not None and self._t_open is not None
                 else 0.0)
        with self._lock:
            st.rows_dropped += n_rows_lost + len(self._q)
        self._q.clear()
        self._report("write_error",
                     f"recording {self.path}: writing {table} failed ({message}); recording stopped. "
                     f"The file keeps what was flushed before ({rows} rows, the first {since:.1f} s) and stays "
                     f"readable. Free disk space or record to another file.")
        self._file = None
        self._drop_reserve()                  # the writer process is gone: nothing will close the file now
