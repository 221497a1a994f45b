"""A live session from start to end: startup checks, the threads, operator actions, an orderly stop.

`LiveSession` is given its devices already constructed (the real ones by `alfs session`, simulated ones
by `alfs demo`): an open `SensorLink`, an EMG source (or None), an unopened stimulator driver (or None for
acquisition only). `start()` runs the startup checks, each failing with a message that says what to do:

=================================  ===========================================================================
check                              refusal
=================================  ===========================================================================
sensor answers                     no frame from the port within 3 s (LinkError: port, baud rate, pairing)
calibration is this sensor's       the record's board id differs from the sensor's IDENTIFY (ConfigError)
EMG stream                         not found / ambiguous / wrong channels, rate or units (the source's error,
                                   listing the streams seen)
stimulator answers                 the driver's open timed out (StimulatorError naming the port)
profile covers the controller      a muscle the controller drives has no channel (ConfigError)
=================================  ===========================================================================

then re-tares the calibration on an unloaded second (as ``alfs stream --calibration``) and measures the
tangential chip's rate there, builds the pipeline, opens the recording and starts the loop. The session
starts DISARMED: everything runs and is recorded, stimulation is zero, until the operator arms it (`arm`).

Arming is refused (`ArmRefusedError`, every reason with what to do; an ``arm_refused`` event) while any of
these holds:

- the start-up re-tare moved the offset beyond the record's ``max_offset_drift_n`` (a hand on the rim, a
  loose mount), until a re-tare during the session (`request_retare`, key `r`) is within it;
- the recording failed (write error, writer stuck): for the rest of the session, since nothing would be
  recorded;
- the operator's key input ended (`key_input_lost`): nobody could stop by key;
- the sensor's supply is at the brown-out level (`alfs.session.supply`);
- a re-tare is in progress.

Stop (`stop`, `q`, Ctrl-C, a signal): zero first (the governor disarms and stops the stimulator), then the
loop, the sources, then the recording is closed; what was saved and where is in the returned summary.
"""
from __future__ import annotations

import json
import logging
import math
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from alfs.errors import ArmRefusedError, ConfigError, LinkError, StimulatorError
from alfs.model.parameters import MUSCLE_NAMES
from alfs.protocol.frames import HealthFrame, IdentifyFrame, SampleFrame
from alfs.recording.link_events import LinkEventTap
from alfs.session.build import PipelineInputs, build_pipeline, stimulated_muscles
from alfs.session.faults import NO_FAULTS, FaultInjector
from alfs.session.governor_replay import limits_to_json
from alfs.session.loop import SessionLoop
from alfs.session.sink import CLAMP_CODES, TICK_FLAG_NAMES, SessionSink, session_layout
from alfs.session.supply import SupplyMonitor

log = logging.getLogger(__name__)

UNSET_BOARD = 0xFFFFFFFF


class StartupTee:
    """Reads the link for the startup steps (identity, re-tare, rate) and keeps every frame it returns, so
    that the recording, opened afterwards, still gets them first and in order."""

    def __init__(self, link):
        self.link = link
        self.kept = []

    def read(self, timeout_s=None):
        rx = self.link.read(timeout_s)
        if rx is not None:
            self.kept.append(rx)
        return rx

    def chip_times_s(self, chip: int) -> np.ndarray:
        return np.array([rx.t_device_us * 1e-6 for rx in self.kept
                         if isinstance(rx.frame, SampleFrame) and rx.frame.chip == chip and not rx.frame.timeout
                         and rx.t_device_us is not None])


def check_board(record, identify) -> str:
    """Refuse (ConfigError) a calibration made for another board; returns a warning text otherwise ('' if none)."""
    from alfs.calibration.session import check_identity

    if identify is None:
        raise LinkError("the sensor did not identify itself (no IDENTIFY frame): cannot check that calibration "
                        f"{record.source_path or record.sensor_id} belongs to it; check the firmware "
                        f"(`alfs check-sensor`)")
    want = (record.data.get("device") or {}).get("board_id")
    have = int(identify.board_id)
    if want is not None:
        want_i = int(str(want), 16)
        if want_i != have:
            raise ConfigError(
                f"calibration {record.source_path or record.sensor_id} was made for board {want_i:08x}, the "
                f"connected sensor is board {have:08x}: its forces would be wrong. Use this sensor's record "
                f"(calibration/records/), or calibrate it (`alfs calibrate`)")
    warning = check_identity(record, identify)
    if have == UNSET_BOARD and not warning:
        warning = ("the sensor has no board id (EEPROM unset), nor has its calibration record: sensors cannot be "
                   "told apart; give it one with `alfs set-board-id` and recalibrate")
    return warning


@dataclass
class SessionSummary:
    """What a session did (the CLI prints it; the demo checks it)."""

    path: str
    duration_s: float
    frames: int
    samples: list
    ticks: int
    emg_chunks: int
    emg_samples: int
    commands: int
    acks: int
    faults: list
    rows_written: dict
    rows_dropped: int
    closed_cleanly: bool
    recorder_faults: list = field(default_factory=list)
    stimulated_s: dict = field(default_factory=dict)
    peak_acknowledged: dict = field(default_factory=dict)
    unit: str = "mA"
    caps: dict = field(default_factory=dict)
    recorder_failed_at_s: float | None = None


def decoder_errors(link) -> int:
    """Chunks the link's decoder rejected so far (CRC, COBS, length), 0 without a decoder."""
    ds = getattr(getattr(link, "decoder", None), "stats", None)
    return (ds.crc_errors + ds.cobs_errors + ds.length_errors) if ds is not None else 0


class LiveSession:
    """One session (module docstring).

    Parameters
    ----------
    settings : SessionSettings
    profile : alfs.stim.profile.Profile
    calibration : CalibrationRecord (required: the pipeline works in newtons)
    control : alfs.session.control.ControlSetup
    link : SensorLink, open
    record_path : path of the recording to create
    emg : alfs.emg.lsl_source.LslEmgSource, open, or None
    stimulator : Stimulator driver (unopened) or None (acquisition only)
    injector : FaultInjector
    clock : callable
    out : callable(str) for operator messages (the view prints them)
    session_text : str
        The session file's text (stored in the recording).
    watchdog_s : float, optional (default: the session file's)
    overrides : dict, optional
        The command line's overrides of the session file ({"--port": ..., "--stimulator": ...}), already
        applied to `settings` (alfs.session.devices.effective_settings); recorded (attribute
        ``command_line_overrides`` and an event).
    lsl_out : bool
        Also publish the forces, the phase and the governed intensities as LSL outlets
        (`alfs.recording.lsl_out.SessionOutlets`, ``--lsl-out``; off by default: they are visible on the
        network, and turning them on warns so). Each sample carries the time of its row in the recording
        (forces/samples, pipeline/ticks, stim/commands).
    """

    def __init__(self, settings, profile, calibration, control, link, record_path, *, emg=None, stimulator=None,
                 injector: FaultInjector = NO_FAULTS, clock=time.monotonic, out=None, session_text: str = "",
                 governor_kw: dict | None = None, lsl_out: bool = False, overrides: dict | None = None):
        self.settings = settings
        self.profile = profile
        self.calibration = calibration
        self.control = control
        self.link = link
        self.record_path = record_path
        self.emg = emg
        self.stimulator = stimulator
        self.injector = injector
        self.clock = clock
        self.out = out or (lambda msg: log.info("%s", msg))
        self.session_text = session_text
        self.governor_kw = dict(governor_kw or {})
        self.lsl_out = bool(lsl_out)
        self.overrides = dict(overrides or {})
        self.outlets = None
        self.governor = None
        self.recorder = None
        self.sink = None
        self.loop = None
        self.link_tap = None                   # LinkEventTap: link/events, link/outages, link/counters
        self.pipeline = None
        self.inputs = None
        self.warnings: list[str] = []
        self.t_start_s = None
        self._closed = False
        self._lock = threading.Lock()
        self._arm_blocks: dict[str, str] = {}  # why arming is refused now: retare, recorder, keys, supply
        self.supply = SupplyMonitor()
        self.startup_retare = None             # the start-up re-tare's RetareResult (None without re-tare)
        self._retare = None                    # a re-tare during the session (alfs.session.retare)
        self.recorder_failure = None           # the RecorderFault that stopped the recording, if any
        self.end_kind = ""                     # how it ended (alfs.session.operator.END_EXIT_CODES)
        self.end_signal = None
        self.countdown_text = ""
        self.decoder_errors_at_start = 0       # rejected while connecting (start): not shown as link errors

    # -- startup -------------------------------------------------------------------------------------------
    def start(self) -> "LiveSession":
        """Startup checks, re-tare, recording, loop (module docstring). Raises with an actionable message."""
        tee = StartupTee(self.link)
        identify = self._wait_identify(tee)
        record = self.calibration
        if record is None:
            raise ConfigError("a live session needs the sensor's calibration record (forces in N); to record raw "
                              "counts only, use `alfs stream --record`")
        warning = check_board(record, identify)
        if warning:
            self._warn(warning)
        if self.stimulator is not None and self.profile.ramp_s == 0:
            self._warn(f"profile {self.profile.source}: ramp_s = 0: no start ramp after arming or resuming (only "
                       f"the slew limit, {self.profile.slew_per_s:g} {self.profile.unit}/s, smooths the first rise)")
        stimulated = stimulated_muscles(self.settings, self.profile, self.control.tables)
        if self.settings.emg.enabled and self.emg is None and self.settings.control.fusion == "assist_as_needed":
            raise ConfigError(f"{self.settings.source}: fusion 'assist_as_needed' needs the EMG stream "
                              f"[emg] {self.settings.emg.stream_name!r}")
        self.tap = None
        if self.stimulator is not None:
            from alfs.stim.governor import Governor
            from alfs.session.stim_tap import AckTap
            self.tap = AckTap(self.stimulator, self.clock)
            self.governor = Governor(self.profile, self.tap,
                                     watchdog_s=self.settings.stimulation.watchdog_ms / 1e3, clock=self.clock,
                                     on_event=self._governor_event, **self.governor_kw)
            try:
                self.governor.open()
            except StimulatorError as exc:
                raise StimulatorError(f"stimulator not answering: {exc}. Check that it is switched on, in its "
                                      f"remote/ScienceMode state, and that the spec {self.settings.stimulation.stimulator!r} "
                                      f"names its port") from exc
        record, rate = self._retare_and_rate(tee, record)
        emg_rate, emg_n, emg_unit = (float("nan"), 0, "")
        if self.emg is not None:
            emg_rate, emg_n, emg_unit = float(self.emg.info.rate_hz), int(self.emg.info.n_channels), "V"
        self.inputs = PipelineInputs(rate, tuple(float(x) for x in record.offset_counts), emg_rate, emg_n, emg_unit)
        converter = record
        self.pipeline = build_pipeline(self.settings, self.control, self.profile, converter, self.inputs,
                                       self.injector)
        self._open_recorder(record, identify, stimulated, len(tee.kept))
        for rx in tee.kept:                       # the startup frames, first and in order
            self.sink.frame(rx)
        self.t_start_s = self.clock()
        self.injector.set_start(self.t_start_s)
        # chunks the decoder rejected while connecting (the first bytes read are usually the tail of a frame
        # the board sent before the port was opened: a resync, not a link fault); the view counts from here
        self.decoder_errors_at_start = decoder_errors(self.link)
        self.sink.event("info", "session_start", f"session started disarmed; tick rate {rate:.2f} Hz; "
                        f"{len(tee.kept)} frames read during the startup checks; decoder: "
                        f"{self.decoder_errors_at_start} chunk(s) rejected while connecting",
                        "session", self.t_start_s)
        for w in self.warnings:
            self.sink.event("warning", "startup", w, "session", self.t_start_s)
        for key, text in self._arm_blocks.items():
            self.sink.event("warning", "arm_blocked", f"{key}: {text}", "session", self.t_start_s)
        if self.overrides:
            self.sink.event("info", "overrides", "command line over the session file: " + ", ".join(
                f"{k} {v}" if v is not True else k for k, v in self.overrides.items()), "session", self.t_start_s)
        if self.governor is not None and self.profile.simulated:
            gov = self.governor
            text = (f"profile {self.profile.source} is a simulated participant's (simulated = true); stimulator "
                    + (f"is simulated: {gov.simulated_device}" if gov.simulated_device else
                       f"{self.settings.stimulation.stimulator} MAY BE REAL; operator's override: "
                       f"{gov.simulated_profile_override}"))
            self.sink.event("warning" if not gov.simulated_device else "info", "simulated_profile", text,
                            "session", self.t_start_s)
            if not gov.simulated_device:
                self._warn(text)
        for rx in tee.kept:                       # the supply readings of the startup second
            if isinstance(rx.frame, HealthFrame):
                self._on_health(rx.frame, rx.rx_host_s)
        if self.lsl_out:
            from alfs.recording.lsl_out import SessionOutlets
            self.outlets = SessionOutlets(True, self.profile.channel_numbers).open()
            text = (f"LSL outlets {', '.join(self.outlets.names)} are on: every machine LSL discovery reaches can "
                    f"see and record them")
            self.warnings.append(text)
            self.out(f"warning: {text}")
            self.sink.event("warning", "lsl_out", text, "session", self.clock())
        self.loop = SessionLoop(self.pipeline, self.link, self.sink, self.governor, self.emg,
                                self.profile.frequency_hz, self.injector, self.clock, tap=self.tap,
                                outlets=self.outlets, link_tap=self.link_tap)
        self.loop.set_first_frame_index(len(tee.kept))
        self.loop.on_health = self._on_health
        self.loop.expected_board_id = int(identify.board_id) if identify is not None else None
        self.loop.on_sensor_reboot = self._on_sensor_reboot
        if self.emg is not None:
            self.loop.emg_batch_samples = max(1, int(round(self.settings.emg.batch_ms / 1e3 * emg_rate)))
            if hasattr(self.emg, "min_chunk_s"):     # the inlet thread wakes per half batch, not per LSL chunk
                self.emg.min_chunk_s = self.settings.emg.batch_ms / 2e3
        self.loop.start()
        return self

    def _warn(self, text):
        self.warnings.append(text)
        self.out(f"warning: {text}")

    def _wait_identify(self, tee, timeout_s: float = 5.0):
        from alfs.protocol import CommandCode
        deadline = self.clock() + timeout_s
        got_any = False
        asked = False
        while self.clock() < deadline:
            if self.link.identify is not None:
                return self.link.identify
            rx = tee.read(0.1)
            if rx is not None:
                got_any = True
                if isinstance(rx.frame, IdentifyFrame):
                    return rx.frame
                if not asked:
                    asked = True
                    threading.Thread(target=self._ask_identify, args=(CommandCode.IDENTIFY,), daemon=True).start()
        if not got_any:
            port = getattr(self.link, "port", "?")
            raise LinkError(f"sensor not found: no frame from {port} within {timeout_s:g} s. Is the ALFS switched on "
                            f"and paired (Bluetooth), is {port} its port, and is the baud rate 57600?")
        return self.link.identify

    def _ask_identify(self, code):
        try:
            self.link.send_command(code, timeout_s=1.0)
        except Exception as exc:     # the identity check reports the missing frame
            log.info("IDENTIFY not answered: %s", exc)

    def _retare_and_rate(self, tee, record):
        from alfs.calibration.session import retare
        from alfs.calibration.source import LinkReadingSource
        if record is not None and self.settings.sensor.retare:
            self.out("re-tare: keep the pushrim unloaded for a second...")
            res = retare(record, LinkReadingSource(tee), clock=self.clock)
            self.startup_retare = res
            if res.warning:
                self._warn(res.warning)
            if res.drift_exceeded and self.stimulator is not None:
                self._arm_blocks["retare"] = (
                    f"the start-up re-tare moved the offset by tangential {res.drift_n[0]:+.1f} N, radial "
                    f"{res.drift_n[1]:+.1f} N, more than the record allows ({record.max_offset_drift_n:g} N): a "
                    f"hand or a load on the pushrim at start, or a loose mount. Keep the rim unloaded and press r "
                    f"to re-tare; if it stays beyond the limit, check the mounting and recalibrate")
                self.out(f"ARMING REFUSED until a re-tare within the limit: {self._arm_blocks['retare']}")
            record = res.record
        else:
            t_end = self.clock() + 1.0
            while self.clock() < t_end:
                tee.read(0.05)
        t0 = tee.chip_times_s(0)
        if len(t0) < 10:
            raise LinkError(f"the tangential chip (HX711 #0) sent {len(t0)} samples in the startup second: "
                            f"check the sensor (`alfs check-sensor`)")
        rate = (len(t0) - 1) / (t0[-1] - t0[0])
        if not 60.0 <= rate <= 100.0:
            raise LinkError(f"the tangential chip runs at {rate:.1f} Hz, expected 80-95 Hz (HX711 RATE pin high; "
                            f"a low RATE pin gives 10 Hz): check the board, `alfs check-sensor`")
        return record, float(rate)

    def _open_recorder(self, record, identify, stimulated, startup_frames: int):
        from alfs.recording.writer import SessionRecorder
        emg_names = ()
        if self.emg is not None:
            names = {c.channel - 1: c.muscle for c in self.profile.emg.channels}
            emg_names = tuple(names.get(i, f"ch{i + 1}") for i in range(int(self.emg.info.n_channels)))
        stim_channels = self.profile.channel_numbers if self.governor is not None else ()
        layout = session_layout(emg_names, stim_channels, MUSCLE_NAMES)
        ident = None
        if identify is not None:
            ident = {"fw_version": identify.fw_version, "build_id": f"{identify.build_id:08x}",
                     "board_id": f"{identify.board_id:08x}", "baud_hundreds": identify.baud_hundreds}
        attrs = {"session_settings": json.dumps(self.settings.to_dict(), sort_keys=True),
                 "pipeline_inputs": json.dumps(self.inputs.to_dict(), sort_keys=True),
                 "tick_flag_names": json.dumps(list(TICK_FLAG_NAMES)),
                 "clamp_codes": json.dumps(CLAMP_CODES), "stimulated_muscles": json.dumps(sorted(stimulated)),
                 "stimulation": self.governor is not None,
                 "stimulator": self.settings.stimulation.stimulator if self.governor is not None else "",
                 "devices_resolved": json.dumps(self._resolved_devices(), sort_keys=True),
                 "command_line_overrides": json.dumps(self.overrides, sort_keys=True),
                 "simulated_profile_override": (self.governor.simulated_profile_override
                                                if self.governor is not None else ""),
                 "reference_cycle": self.control.cycle.provenance,
                 "reference_period_s": float(self.control.period_s),
                 "tables_key": getattr(self.control, "key", ""),
                 "startup_frames": int(startup_frames),
                 "stimulator_limits": limits_to_json(self.governor.limits) if self.governor is not None else "",
                 "calibration_retared_offset_counts": json.dumps(list(self.inputs.offset_counts)),
                 "fault_plan": json.dumps([vars(i) for i in self.injector.plan], default=str)}
        self.recorder = SessionRecorder(
            self.record_path, layout, session_file=self.session_text or self.settings.to_toml(),
            profile=self.profile.to_dict(), calibration=record.to_dict(),
            firmware_identity=ident, attrs=attrs, on_fault=self._recorder_fault, clock=self.clock)
        self.recorder.open()
        self.sink = SessionSink(self.recorder, self.profile.modulation, self.injector)
        # the link's events, outages and counters as `alfs stream --record` records them (the loop polls it)
        self.link_tap = LinkEventTap(self.link, self.recorder)
        self.recorder.link_event("open", f"{getattr(self.link, 'port', '?')} at "
                                         f"{getattr(self.link, 'baudrate', '?')} baud", self.clock())

    def _resolved_devices(self) -> dict:
        """The ports as given and where they lead (a symlink such as /dev/serial/by-id/..., or a pty)."""
        import os
        from alfs.session.devices import _port_of_spec
        out = {"sensor_port": str(getattr(self.link, "port", self.settings.sensor.port) or "")}
        out["sensor_port_resolved"] = os.path.realpath(out["sensor_port"]) if out["sensor_port"] else ""
        if self.governor is not None:
            spec = self.settings.stimulation.stimulator
            out["stimulator"] = spec
            port = _port_of_spec(spec)
            out["stimulator_port_resolved"] = os.path.realpath(port) if port else ""
            out["stimulator_simulated"] = self.governor.simulated_device
        return out

    # -- callbacks -------------------------------------------------------------------------------------------
    def _governor_event(self, ev):
        """Governor events into events/log: operator actions, clamps, and the faults the governor raised
        itself (watchdog, stimulator errors); faults the loop raised are recorded by the loop."""
        if self.sink is None:
            return
        try:
            if ev.kind == "fault":
                if self.loop is not None and self.loop.raising == threading.get_ident():
                    return                      # the loop records this one itself (SessionLoop._fault)
                code, _, detail = ev.detail.partition(": ")
                from alfs.stim.faults import FaultKind
                try:
                    msg = FaultKind(code).message(detail)
                except ValueError:
                    msg = ev.detail
                if self.loop is not None:
                    self.loop.last_fault = f"[{code}] {msg}"
                self.sink.event("fault", code, msg, "governor", ev.t_s)
                return
            kind = "operator" if ev.kind in ("arm", "disarm", "pause", "resume") else (
                "condition" if ev.kind.startswith("clamp") else "info")
            self.sink.event(kind, ev.kind, ev.detail, "governor", ev.t_s)
        except Exception:
            log.exception("governor event not recorded")

    def _recorder_fault(self, fault):
        self.out(f"RECORDING FAULT: {fault.message}")
        if fault.kind in ("write_error", "writer_stuck", "disk_full") and self.recorder_failure is None:
            self.recorder_failure = fault
            self._arm_blocks["recorder"] = (
                f"the recording failed ({fault.message}): nothing more would be recorded. End this session (q) "
                f"and start a new one with --record on a disk with space")
        if self.governor is not None:
            from alfs.stim.faults import FaultKind
            self.governor.fault(FaultKind.recorder_error, fault.message)
        if self.loop is not None:
            self.loop.last_fault = f"[recorder_error] {fault.message}"

    # -- operator --------------------------------------------------------------------------------------------
    def arm_refusals(self) -> list[str]:
        """Why arming is refused now (empty: it is allowed); module docstring."""
        out = [text for key, text in self._arm_blocks.items()]
        if self._retare is not None and self._retare.running:
            out.append("a re-tare is in progress: wait for its result")
        return out

    def arm(self, reason: str) -> None:
        """Arm stimulation (explicit operator action, recorded with its reason). Raises ArmRefusedError with
        every reason while arming is refused (module docstring)."""
        if self.governor is None:
            raise ConfigError("this session has no stimulator (--no-stimulation): nothing to arm")
        if not reason.strip():
            raise ConfigError("arming needs a reason (recorded)")
        refused = self.arm_refusals()
        if refused:
            text = "; ".join(refused)
            self.note("operator", "arm_refused", f"{reason}: refused: {text}")
            raise ArmRefusedError(f"arming refused: {text}")
        self.governor.arm(reason)
        self.sink.event("operator", "arm_request", reason, "operator", self.clock())

    def note(self, kind: str, code: str, message: str) -> None:
        """An event in the recording (if it is open): operator actions, warnings."""
        if self.sink is not None:
            try:
                self.sink.event(kind, code, message, "session", self.clock())
            except Exception:
                log.exception("event %s not recorded", code)

    def key_input_lost(self, why: str) -> bool:
        """The operator's key input ended: nobody can stop by key any more. While stimulation is armed or
        paused: an `operator_stop` fault (zero at once, latched) and True (the session must end). Otherwise
        arming is refused from now on, and False (the session may go on recording)."""
        self._arm_blocks["keys"] = (f"the operator's key input ended ({why}): nobody could stop stimulation by "
                                    f"key; start a new session from a terminal or keep the key pipe open")
        self.note("warning", "keys_lost", why)
        gov = self.governor
        if gov is not None and gov.state.value in ("armed", "paused"):
            from alfs.stim.faults import FaultKind
            gov.fault(FaultKind.operator_stop, f"the operator's key input ended ({why}): nobody can stop "
                                               f"stimulation by key any more, so the session ends")
            return True
        return False

    def request_retare(self) -> str:
        """Start a re-tare during the session (key `r`; module docstring of alfs.session.retare); returns what
        to tell the operator. Refused while stimulation is armed (the forces must not change under the
        controller): pause first."""
        if self.loop is None:
            raise ConfigError("the session is not running")
        if self.calibration is None or not self.settings.sensor.retare:
            raise ConfigError(f"{self.settings.source}: [sensor] retare = false: this session does not re-tare")
        if self.governor is not None and self.governor.state.value == "armed":
            raise ConfigError("not while stimulation is armed: press space to pause first, keep the pushrim "
                              "unloaded, then r")
        if self._retare is not None and self._retare.running:
            return "a re-tare is already in progress"
        from alfs.session.retare import SessionRetare
        self._retare = SessionRetare(self.calibration, self._retare_done, clock=self.clock)
        self.loop.frame_feed = self._retare.feed
        self._retare.start()
        self.note("operator", "retare_request", "operator pressed r")
        return "re-tare: keep the pushrim unloaded for a second..."

    def _retare_done(self, res, error) -> None:
        if self.loop is not None:
            self.loop.frame_feed = None
        if error is not None:
            text = f"re-tare failed: {error} Keep the pushrim unloaded and press r again"
            self.note("warning", "retare_failed", text)
            self.out(text)
            return
        self.loop.set_offset_counts(res.record.offset_counts, res.drift_n)
        drift = f"tangential {res.drift_n[0]:+.2f} N, radial {res.drift_n[1]:+.2f} N from the calibration"
        if res.drift_exceeded:
            if self.stimulator is not None:
                self._arm_blocks["retare"] = (
                    f"the re-tare moved the offset by {drift}, more than the record allows "
                    f"({self.calibration.max_offset_drift_n:g} N): check the mounting and recalibrate, or keep "
                    f"the rim unloaded and press r again")
            text = f"re-tare: {res.warning} Arming stays refused."
            self.note("warning", "retare", text)
        else:
            self._arm_blocks.pop("retare", None)
            text = f"re-tare done: offset {drift}, within the record's limit; applied"
            self.note("info", "retare", text)
        self.out(text)

    def _on_health(self, frame, t_s) -> None:
        """A HEALTH frame (loop thread, or the startup frames): the supply level (alfs.session.supply)."""
        change = self.supply.step(frame.vcc_min_mv, t_s)
        if change is None:
            return
        refusal = self.supply.arm_refusal
        if refusal:
            self._arm_blocks["supply"] = refusal
        else:
            self._arm_blocks.pop("supply", None)
        self.out(("warning: " if change.level != "ok" else "") + change.message)
        if self.sink is not None:
            try:
                self.sink.event("condition", change.code, change.message, "sensor", t_s)
            except Exception:
                log.exception("supply event not recorded")

    def pause(self) -> None:
        """Zero stimulation at once (space); `resume` ramps up again."""
        if self.governor is not None:
            self.governor.pause()

    def resume(self) -> None:
        if self.governor is not None:
            self.governor.resume()

    def toggle_pause(self) -> str:
        if self.governor is None:
            return "no stimulator"
        st = self.governor.state.value
        if st == "armed":
            self.pause()
            return "paused"
        if st == "paused":
            self.resume()
            return "resumed"
        return st

    def rates_hz(self) -> tuple:
        return self.loop.rates_hz() if self.loop is not None else (math.nan,) * 3

    @property
    def state(self) -> str:
        return self.governor.state.value if self.governor is not None else "acquisition"

    def _on_sensor_reboot(self, identify, same_board: bool) -> None:
        """The loop saw the sensor reboot: say it on the screen; another board refuses arming to the end."""
        if not same_board:
            self._arm_blocks["board"] = (f"the sensor rebooted as another board ({identify.board_id:08x}) than the "
                                         f"calibration record's: restart the session with that board's record")
        self.out(f"SENSOR REBOOTED (board {identify.board_id:08x}, firmware {identify.fw_version}): stimulation "
                 f"stopped (sensor_reset); check its battery; re-arm once the force trace is live")

    # -- stop ------------------------------------------------------------------------------------------------
    def stop_now(self, reason: str) -> None:
        """Zero stimulation at once (any thread: the key reader calls it the moment q is read): while armed or
        paused, an operator `stop` event (its time taken before the zero, as `stop` does) and a disarm. The
        orderly `stop` follows from the operator's loop."""
        gov = self.governor
        if gov is None or gov.state.value not in ("armed", "paused"):
            return
        t = self.clock()                    # the request's time, before the zero (as `stop` records it)
        if self.sink is not None:
            try:
                self.sink.event("operator", "stop", f"{reason}: zero now, the session ends next", "operator", t)
            except Exception:               # the zero must not wait for the recording
                log.exception("stop event not recorded")
        gov.disarm(reason)

    def quiesce(self, reason: str) -> None:
        """The end is coming and the inputs will stop on purpose: zero stimulation now (disarm), then keep
        recording what is in flight without calling the stopping inputs a fault (an event says so)."""
        if self.governor is not None:
            self.governor.disarm(reason)
        if self.loop is not None:
            self.loop.ending = True
        if self.sink is not None:
            self.sink.event("info", "ending", f"{reason}: stimulation zeroed; inputs stop on purpose from here "
                            f"(staleness is not a fault any more)", "session", self.clock())

    def stop(self, reason: str = "operator stop") -> SessionSummary:
        """Zero first, then the loop and sources, then close the recording. Idempotent."""
        with self._lock:
            if self._closed:
                return self._summary
            self._closed = True
        now = self.clock()
        if self.governor is not None and self.governor.state.value in ("armed", "paused"):
            try:
                self.governor.disarm(reason)
            except Exception:
                log.exception("disarm at stop failed")
        if self.sink is not None:
            self.sink.event("operator", "stop", reason, "operator", now)
        if self.loop is not None:
            self.loop.stop()
        if self.governor is not None:
            self.governor.close()
            if self.loop is not None:
                self.loop._poll_ack(self.clock())      # the last writes, for the accounting
        if self.emg is not None:
            try:
                self.emg.close()
            except Exception:
                log.exception("closing the EMG source failed")
        if self.outlets is not None:
            self.outlets.close()
        try:
            if self.link_tap is not None and self.recorder is not None:
                self.link_tap.close(self.clock())       # the last counters; an outage going on (end NaN)
        except Exception:
            log.exception("link outages not recorded")
        rec = self.recorder.close() if self.recorder is not None else None
        st = self.loop.stats if self.loop is not None else None
        failed_at = None
        if self.recorder_failure is not None and self.t_start_s is not None:
            failed_at = float(self.recorder_failure.t_host_s) - self.t_start_s
        self._summary = SessionSummary(
            str(self.record_path), (now - self.t_start_s) if self.t_start_s else 0.0,
            st.frames if st else 0, list(st.samples) if st else [0, 0], st.ticks if st else 0,
            st.emg_chunks if st else 0, st.emg_samples if st else 0, st.commands if st else 0, st.acks if st else 0,
            [str(f) for f in (self.governor.faults if self.governor is not None else ())],
            dict(rec.rows_written) if rec else {}, rec.rows_dropped if rec else 0, rec.closed_cleanly if rec else False,
            [f.message for f in rec.faults] if rec else [],
            peak_acknowledged=dict(st.peak_acknowledged) if st else {}, unit=self.profile.unit,
            caps={ch: c for ch, (c, _) in self.governor.caps.items()} if self.governor is not None else {},
            recorder_failed_at_s=failed_at)
        return self._summary
