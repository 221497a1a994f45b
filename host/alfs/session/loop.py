"""The session loop: one thread runs the pipeline on every force sample and hands the targets to the governor.

Threads of a live session (docs/session.md, "Threads"):

- the SensorLink reader (alfs.link): reads the port, queues `Received` frames;
- the EMG source (alfs.emg.lsl_source): pulls LSL chunks, queues them;
- this loop: waits on the link's queue (10 ms timeout), drains the EMG queue first (so every tick sees all
  EMG that arrived before its sample), then runs the pipeline on each frame, gives the targets to the
  governor (`Governor.command`: arithmetic and a one-slot mailbox, never a device wait) on every tick (the
  device applies an update at its next pulse, so commanding only once per pulse period would save a little
  CPU, but the governor's watchdog would then measure a decimated command stream and fire up to a pulse
  period earlier on an input gap), queues everything
  on the recorder, publishes a snapshot for the view; on a timeout it checks the inputs' staleness;
- the governor's writer (the only caller of the driver's `_write`) and watchdog (zeroes the stimulator when
  this loop stops commanding, even if it is stuck);
- the recorder's writer (alfs.recording: drains its queue into HDF5, flushes every 0.5 s);
- the view (alfs.session.view) and the key reader.

Nothing in this loop touches the disk, the terminal or a device; it never sleeps except in the link wait
(and an injected stall). Every fault it sees ends in `Governor.fault` (zero at once, latched), an event in
the recording and the message in the snapshot.
"""
from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from alfs.protocol import constants as C
from alfs.protocol.frames import IdentifyFrame, ReplyFrame, SampleFrame, StatusFrame
from alfs.session.emg_stage import NO_PULSES, PulseTrain
from alfs.session.faults import NO_FAULTS, FaultInjector, InjectedFault

log = logging.getLogger(__name__)

#: EMG source conditions (alfs.emg.health.CONDITION_KINDS) after which the stream cannot be trusted, and the
#: fault each one is with fusion assist_as_needed (stale and flat go through the pipeline's own checks, which
#: replay reproduces).
EMG_FAULT_CONDITIONS = {"lost": "emg_lost", "source_changed": "emg_source_changed",
                        "impostor": "emg_source_changed", "clock_reset": "emg_source_changed",
                        "clock_jump": "emg_clock", "overflow": "emg_overflow"}


@dataclass
class LoopStats:
    frames: int = 0
    samples: list = field(default_factory=lambda: [0, 0])
    ticks: int = 0
    emg_chunks: int = 0
    emg_samples: int = 0
    commands: int = 0
    acks: int = 0
    faults: int = 0
    loop_errors: int = 0
    compute_s_max: float = 0.0
    peak_acknowledged: dict = field(default_factory=dict)   # channel -> highest intensity the device confirmed


class SessionLoop:
    """The loop thread (module docstring).

    Parameters
    ----------
    pipeline : alfs.session.pipeline.Pipeline
    link : SensorLink (or anything with ``read(timeout_s)`` returning `Received` records or None)
    sink : alfs.session.sink.SessionSink
    governor : alfs.stim.governor.Governor or None
        None: acquisition only (``--no-stimulation``).
    emg : alfs.emg.lsl_source.LslEmgSource (``read() -> list[EmgChunk]``, non-blocking; ``conditions()``) or None
    frequency_hz : float
        Stimulation frequency (the blanking schedule).
    injector : FaultInjector
    clock : callable
        Host monotonic time, s.
    tap : alfs.session.stim_tap.AckTap or None
        The tap on the governor's driver: every write and its ack is recorded from it.
    outlets : alfs.recording.lsl_out.SessionOutlets or None
        ``--lsl-out``: each recorded force row, tick and command is also pushed, stamped with its recorded time.
    """

    def __init__(self, pipeline, link, sink, governor=None, emg=None,
                 frequency_hz: float = 0.0, injector: FaultInjector = NO_FAULTS, clock=time.monotonic,
                 wait_s: float = 0.01, tap=None, outlets=None, link_tap=None):
        self.pipeline = pipeline
        self.link = link
        self.sink = sink
        self.governor = governor
        self.tap = tap
        self.link_tap = link_tap              # LinkEventTap: the link's events/outages/counters, polled here
        self.outlets = outlets
        self.emg = emg
        self.frequency_hz = float(frequency_hz)
        self.injector = injector
        self.clock = clock
        self.wait_s = float(wait_s)
        self.stats = LoopStats()
        self.snapshot: dict = {}
        self.last_fault: str = ""
        self._raised: set = set()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._frame_index = 0
        self._recent_cmds: deque = deque(maxlen=64)
        self._pulses = NO_PULSES
        self._emg_chunk_index = 0
        self._pending = []                    # EMG chunks recorded, not yet given to the pipeline
        self._pending_n = 0
        self.emg_batch_samples = 80           # 40 ms at 2 kHz (alfs.session.pipeline.Pipeline.on_emg_batch)
        self._last_check_s = -math.inf
        self.trace = deque(maxlen=400)        # (t, tangential_n, radial_n, phase_pct) for the view
        self.last_command = None              # the latest GovernedCommand (the view)
        self._chip_t = (deque(maxlen=200), deque(maxlen=200))
        self._emg_rx = deque(maxlen=200)
        self.on_frame = None                  # optional callable(rx) for tests/benches (in the loop thread)
        self.raising = None                   # the thread inside Governor.fault called by this loop (its id)
        self.ending = False                   # the session is ending: inputs stop on purpose (no stale faults)
        self.emg_tap = None                   # a list: every EMG chunk (samples V, t_host_s) is appended (MVC step)
        self._pending_mvc = None              # MVC levels to apply from the next batch on (`set_mvc_levels`)
        self.frame_feed = None                # a re-tare in progress (alfs.session.retare.FrameFeed): every frame
        self._pending_offset = None           # (offset_counts, drift_n) to convert with from the next sample on
        self._offset_lock = threading.Lock()
        self.on_health = None                 # callable(health_frame, t_host_s): the supply monitor
        self.expected_board_id = None         # the board id the session's calibration is for (a reboot checks it)
        self.on_sensor_reboot = None          # callable(identify_frame, same_board: bool): the session's arming
        self.sensor_reboots = 0
        self._after_identify_reply = False    # the previous frame was the REPLY to an IDENTIFY command
        self._reset_cause_pending = False     # a reboot seen: the next STATUS's reset cause is recorded

    def set_offset_counts(self, offset_counts, drift_n) -> None:
        """A re-tare's new offset: applied by the loop thread before the next sample, and recorded with that
        sample's frame index (`session/retares`; replay applies it at the same frame)."""
        with self._offset_lock:
            self._pending_offset = (tuple(float(x) for x in offset_counts), tuple(float(x) for x in drift_n))

    def set_first_frame_index(self, n: int) -> None:
        """Frames already recorded before the loop (the startup checks'): the loop's first is number `n`."""
        self._frame_index = int(n)

    # -- thread --------------------------------------------------------------------------------------------
    def start(self) -> "SessionLoop":
        self._thread = threading.Thread(target=self._run, name="session-loop", daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout_s: float = 5.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout_s)
            if self._thread.is_alive():
                log.error("session loop did not stop within %.1f s", timeout_s)
            self._thread = None

    @property
    def alive(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def _run(self):
        while not self._stop.is_set():
            try:
                self.step(self.wait_s)
            except Exception as exc:          # a bug in the loop: zero, message, event; keep recording
                self.stats.loop_errors += 1
                log.exception("session loop error")
                self._fault("exception", f"session loop: {type(exc).__name__}: {exc}", self.clock(), "session")

    # -- one iteration ---------------------------------------------------------------------------------------
    def step(self, wait_s: float) -> int:
        """One iteration: drain EMG, wait up to `wait_s` for frames, process them. Returns frames processed."""
        now = self.clock()
        inj = self.injector.check("loop_stall", now)
        if inj is not None:
            stall = inj.value if math.isfinite(inj.value) else 0.5
            self._event("info", "injected", f"injected loop stall of {stall:.3f} s", "faults", now)
            time.sleep(stall)
        self._drain_emg()
        rx = self.link.read(wait_s)
        n = 0
        while rx is not None:
            self._frame(rx)
            n += 1
            rx = self.link.read(0)
        now = self.clock()
        if now - self._last_check_s >= 0.01:
            self._last_check_s = now
            f = self.pipeline.check(now)
            if f is not None and not self.ending:
                message = f.message
                if f.kind == "stale_force":
                    message = self._link_cause(message, now)
                self._fault(f.kind, message, now, "session")
            self._emg_conditions(now)
            self._poll_ack(now)
            self._poll_link(now)
        return n

    def _poll_link(self, now: float) -> None:
        """The link's outages and counters into the recording (queued, never waits on the disk). A failure
        here is logged once and ends this bookkeeping only: the recorder reports its own faults."""
        if self.link_tap is None:
            return
        try:
            self.link_tap.poll(now)
        except Exception:
            log.exception("link events not recorded from now on")
            self.link_tap = None

    def _link_cause(self, message: str, now: float) -> str:
        """A stale force's message, told why when the sensor link knows: its port was closed (an outage in
        progress: the Bluetooth link dropped, the sensor's port vanished), instead of only asking whether the
        sensor is on and in range. The pipeline's own message is kept (replay reproduces it) up to its
        question."""
        cur = getattr(self.link, "current_outage", None)
        if cur is None:
            return message
        head = message.split(": is the sensor on and in range?")[0]
        return (f"{head}: the Bluetooth link to the sensor dropped (no data for {1e3 * cur.duration_s(now):.0f} ms, "
                f"{cur.reason}): is the sensor out of range, its battery flat, or its pairing lost? The session "
                f"reconnects by itself when the sensor is back")

    def _drain_emg(self):
        """Record every chunk as it arrives; give them to the pipeline in batches of >= `emg_batch_samples`."""
        if self.emg is None:
            return
        for ch in self.emg.read():
            now = self.clock()
            if self.injector.check("emg_drop", now) is not None:
                continue
            x32 = np.asarray(ch.samples_v, dtype=np.float32)   # what the recording stores; the pipeline uses it
            self.sink.emg(x32, ch.lsl_time_s, ch.t_host_s, ch.rx_host_s, ch.clock_offset_s)
            self._pending.append((x32.astype(np.float64), np.asarray(ch.t_host_s, float), ch.rx_host_s))
            tap = self.emg_tap
            if tap is not None:
                tap.append((self._pending[-1][0], self._pending[-1][1]))
            self._pending_n += len(x32)
            self._emg_chunk_index += 1
            self.stats.emg_chunks += 1
            self.stats.emg_samples += len(x32)
            if len(ch.t_host_s):
                self._emg_rx.append((float(ch.t_host_s[-1]), self.stats.emg_samples))
        if self._pending_n >= self.emg_batch_samples:
            batch, self._pending, self._pending_n = self._pending, [], 0
            first = self._emg_chunk_index - len(batch)
            mvc, self._pending_mvc = self._pending_mvc, None
            if mvc is not None:              # from this batch on (recorded: replay applies them here too)
                self.pipeline.set_mvc_levels(mvc)
                self.sink.mvc_levels(first, mvc)
            self.sink.emg_batch(first, len(batch))
            try:
                self.sink.envelope(self.pipeline.on_emg_batch(batch, self._pulses))
            except Exception as exc:
                self._fault("emg_invalid", f"EMG chunk unusable: {exc}", self.clock(), "emg")

    def _emg_conditions(self, now):
        """The EMG source's condition changes: recorded; those that make the stream untrustworthy fault."""
        if self.emg is None or not hasattr(self.emg, "conditions"):
            return
        for c in self.emg.conditions(now):
            self._event("condition", f"emg_{c.kind}" + ("" if c.active else "_end"), c.message, "emg", c.t_host_s)
            if c.active and c.kind in EMG_FAULT_CONDITIONS and self.pipeline.fusion == "assist_as_needed" \
                    and not self.ending:
                self._fault(EMG_FAULT_CONDITIONS[c.kind], c.message, now, "emg")

    def _frame(self, rx):
        f = rx.frame
        now = self.clock()
        answer, self._after_identify_reply = self._after_identify_reply, (
            isinstance(f, ReplyFrame) and f.code == C.CommandCode.IDENTIFY)
        if isinstance(f, IdentifyFrame) and not answer:
            self._sensor_rebooted(f, rx, now)
        elif isinstance(f, StatusFrame) and self._reset_cause_pending:
            self._reset_cause_pending = False
            from alfs.protocol import describe_reset_cause
            self._event("condition", "sensor_reset_cause", f"the sensor's reset cause: "
                        f"{describe_reset_cause(f.reset_cause)}", "sensor", now)
        if isinstance(f, SampleFrame) and self.injector.check("force_drop", now) is not None:
            return                          # as if it never arrived: not recorded, not processed
        idx = self._frame_index
        self._frame_index += 1
        self.stats.frames += 1
        self.sink.frame(rx)
        if self.on_frame is not None:
            self.on_frame(rx)
        feed = self.frame_feed
        if feed is not None:
            feed.put(rx)
        if not isinstance(f, SampleFrame):
            if self.on_health is not None and hasattr(f, "vcc_min_mv"):
                self.on_health(f, rx.rx_host_s)
            return
        if self._pending_offset is not None:
            with self._offset_lock:
                pending, self._pending_offset = self._pending_offset, None
            self.pipeline.set_offset_counts(pending[0])
            self.sink.retare(idx, pending[0], pending[1])
        self.stats.samples[f.chip] += 1
        t_dev = rx.t_device_us * 1e-6 if rx.t_device_us is not None else math.nan
        if not f.timeout:
            self._chip_t[f.chip].append(t_dev)
        t_host = rx.t_host_s if rx.t_host_s is not None else rx.rx_host_s
        t0 = time.perf_counter()
        d = self.pipeline.on_sample(f.chip, f.seq, f.value, f.flags, t_dev, t_host, rx.rx_host_s, now)
        if d is None:
            return
        compute_s = time.perf_counter() - t0
        self.stats.ticks += 1
        self.stats.compute_s_max = max(self.stats.compute_s_max, compute_s)
        try:
            self.sink.tick(d, idx, compute_s, d.in_push)
        except Exception as exc:
            self._fault("recorder_error", f"the tick could not be queued for recording ({type(exc).__name__}: "
                                          f"{exc})", now, "recorder")
        if self.outlets is not None:
            self._publish_tick(d)
        if d.fault_kind:
            self._fault(d.fault_kind, d.fault_message, now, "pipeline")
        if self.governor is not None:
            self._command(d, now)
        if d.phase_event and d.phase_event not in ("push_end", "onset", "onset_confirmed"):
            self._event("condition", f"phase_{d.phase_event}", f"phase estimator: {d.phase_event} "
                        f"(state {d.phase_state}, confidence {d.confidence:.2f})", "session", now)
        if math.isfinite(d.tangential_n):
            self.trace.append((d.t_decision_s, d.tangential_n, d.radial_n, d.phase_pct))
        self.snapshot = {"decision": d, "t_s": now}

    def _sensor_rebooted(self, f, rx, now):
        """An IDENTIFY frame that does not answer an IDENTIFY command is the one the firmware sends at boot
        (the rule of `alfs.link.sensor_link`): the sensor rebooted under the session. A fault (zero, latched;
        `sensor_reset`): its first samples may still settle, its clock and sequence restart, and a reboot means
        a hung firmware (watchdog) or a failing supply (brown-out) that may strike again mid-push; the operator
        re-arms once the trace is live (the calibration offsets are the host's: still valid). Another board
        id than the calibration's is said in the message and refuses arming (`on_sensor_reboot`)."""
        self.sensor_reboots += 1
        self._reset_cause_pending = True
        same = self.expected_board_id is None or int(f.board_id) == int(self.expected_board_id)
        msg = (f"the sensor rebooted (its boot IDENTIFY came unasked at {rx.rx_host_s:.3f} s, connection "
               f"{rx.connection}: firmware {f.fw_version}, board {f.board_id:08x}, reboot {self.sensor_reboots} of "
               f"the session)")
        if not same:
            msg += (f"; ANOTHER BOARD than the calibration's ({int(self.expected_board_id):08x}): arming is refused, "
                    f"restart the session with this board's calibration record")
        self._event("condition", "sensor_reboot", msg, "sensor", now)
        if self.on_sensor_reboot is not None:
            try:
                self.on_sensor_reboot(f, same)
            except Exception:
                log.exception("on_sensor_reboot failed")
        if not self.ending:
            self._raised.discard("sensor_reset")          # each reboot is reported
            self._fault("sensor_reset", msg, now, "sensor")

    def _command(self, d, now):
        gov = self.governor
        if gov.state.value == "armed" and self._raised:
            self._raised.clear()                      # the operator re-armed: faults may be raised anew
        targets = dict(zip(self.pipeline.muscles, d.target))
        cmd = gov.command(targets, d.t_decision_s)
        self.last_command = cmd
        self.stats.commands += 1
        self.sink.command(d.tick, cmd)
        if self.outlets is not None:
            try:
                self.outlets.intensities(cmd.t_gov_s, [s.current_ma for s in cmd.governed])
            except Exception:            # an outlet is a copy for LabRecorder: the recording has it all
                log.exception("LSL outlet push failed")
        if cmd.fault is not None:
            self._event("fault", cmd.fault.kind.value, cmd.fault.message, "governor", now)
        if cmd.state.value == "armed":
            self._recent_cmds.append((cmd.t_gov_s, d.tick, tuple(cmd.governed)))
        self._poll_ack(now)

    def _publish_tick(self, d):
        """The tick's rows of forces/samples and pipeline/ticks, on the LSL outlets, at their recorded times."""
        try:
            if math.isfinite(d.tangential_raw_n):
                self.outlets.forces(d.t_host_s, d.tangential_raw_n, d.radial_raw_n, d.moment_nm)
            self.outlets.phase(d.t_decision_s, d.phase_pct, d.confidence)
        except Exception:                # an outlet is a copy for LabRecorder: the recording has it all
            log.exception("LSL outlet push failed")

    def _poll_ack(self, now):
        """Record every write the governor's writer made since the last call (from the tap)."""
        if self.tap is None:
            return
        for w in self.tap.drain():
            tick, t_cmd = -1, math.nan
            for t_c, k, sp in reversed(self._recent_cmds):
                if sp == w.setpoints and t_c <= w.t_start_s:
                    tick, t_cmd = k, t_c
                    break
            self.sink.write(w, tick, t_cmd)
            if w.ack is None:
                continue
            self.stats.acks += 1
            stimulating = any(sp.current_ma > 0 for sp in w.ack.setpoints)
            pw = getattr(self.sink, "modulation", "current") == "pulse_width"
            peak = self.stats.peak_acknowledged
            for sp in w.ack.setpoints:        # the intensity: current, or the width of a stimulating channel
                v = (sp.pulse_width_us if sp.current_ma > 0 else 0.0) if pw else sp.current_ma
                if v > peak.get(sp.channel, 0.0):
                    peak[sp.channel] = float(v)
            t0 = self._pulses.t0_s
            if stimulating and math.isnan(t0):
                self._set_pulses(PulseTrain(w.ack.t_host_s, self.frequency_hz))
            elif not stimulating and not math.isnan(t0):
                self._set_pulses(NO_PULSES)

    def _set_pulses(self, train):
        """The blanking schedule changes from the next batch on (its first chunk is the oldest pending one)."""
        self._pulses = train
        if self.emg is not None:
            self.sink.pulse_train(self._emg_chunk_index - len(self._pending), train.t0_s)

    def set_mvc_levels(self, mvc_v) -> None:
        """New MVC levels (V per EMG channel), applied by this loop from its next EMG batch on (any thread)."""
        self._pending_mvc = tuple(float(v) for v in mvc_v)

    def rates_hz(self) -> tuple:
        """(tangential, radial, EMG) rates over the last ~2 s (device time for the chips), Hz."""
        out = []
        for q in self._chip_t:
            v = list(q)
            out.append((len(v) - 1) / (v[-1] - v[0]) if len(v) > 2 and v[-1] > v[0] else math.nan)
        e = list(self._emg_rx)
        out.append((e[-1][1] - e[0][1]) / (e[-1][0] - e[0][0]) if len(e) > 2 and e[-1][0] > e[0][0] else math.nan)
        return tuple(out)

    # -- faults and events -----------------------------------------------------------------------------------
    def _fault(self, kind: str, message: str, t_s: float, source: str):
        if kind in self._raised:
            return
        self._raised.add(kind)
        self.stats.faults += 1
        self.last_fault = f"[{kind}] {message}"
        log.warning("fault %s: %s", kind, message)
        if self.governor is not None:
            from alfs.stim.faults import FaultKind
            try:
                fk = FaultKind(kind)
            except ValueError:
                fk = FaultKind.exception
            # the governor's own event for this fault is not recorded twice; only this thread's: a fault that
            # another thread (the governor's watchdog) raises meanwhile is recorded by the governor's event
            self.raising = threading.get_ident()
            try:
                fault = self.governor.fault(fk, message)
            finally:
                self.raising = None
            message = fault.message
            self.last_fault = f"[{kind}] {message}"
        self._event("fault", kind, message, source, t_s)

    def _event(self, kind, code, message, source, t_s):
        try:
            self.sink.event(kind, code, message, source, t_s)
        except Exception:       # the recorder's own fault path reports its failures
            log.exception("event not recorded: %s %s", code, message)
