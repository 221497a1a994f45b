"""What the session records, in the layout of alfs.recording (docs/recording.md) plus the session's own
columns (listed in `session_layout`): the loop hands each record to `SessionSink`, which only queues it on
the recorder (`alfs.recording.writer.SessionRecorder`, whose writer thread does the disk work).

The extra columns are exactly what `alfs replay` needs to run the recorded inputs through the pipeline in
the order the live loop did (`frame_index` of the triggering frame, the EMG samples consumed before each
tick, the blanking schedule in force for each EMG chunk) and what it compares (phase state and event,
targets, gating, EMG trouble, faults).
"""
from __future__ import annotations

import math

import numpy as np

from alfs.recording.schema import Column, RecordingLayout

#: Bits of pipeline/ticks.tick_flags (also in the file attribute ``tick_flag_names``).
TICK_FLAG_NAMES = ("activation_clipped", "cannot_pull", "reserve_above_threshold", "solver_fallback",
                   "force_out_of_range")


def _c(name, kind, unit, doc, shape=None):
    return Column(name, kind, unit, doc, shape)


def session_layout(emg_names, stim_channels, muscles) -> RecordingLayout:
    """The recording layout of a session: EMG channel names (stream order), stimulation channels, muscles."""
    extra = {
        "pipeline/ticks": (
            _c("frame_index", "i8", "index", "sensor frame (frame_index of sensor/samples) that triggered the tick"),
            _c("rx_host_s", "f8", "s", "host arrival time of that frame"),
            _c("t_device_s", "f8", "s", "device time of that sample (unwrapped t_us / 1e6)"),
            _c("tangential_n", "f8", "N", "filtered tangential force the tick used"),
            _c("radial_n", "f8", "N", "filtered radial force the tick used"),
            _c("moment_nm", "f8", "N·m", "filtered moment the phase estimator used"),
            _c("phase_state", "label", "label", "phase estimator state (waiting, first_push, rhythm, late...)"),
            _c("phase_event", "label", "label", "what this sample did to the phase (onset, onset_confirmed...)"),
            _c("gated", "label", "label", "why every target is 0 (phase_confidence_low, no_phase, fault) or ''"),
            _c("emg_bad", "text", "text", "muscles whose EMG could not be used, as muscle:reason,..."),
            _c("emg_samples", "i8", "count", "EMG samples processed before this tick"),
            _c("fault_kind", "label", "label", "fault this tick raised ('' = none)"),
            _c("fault_message", "text", "text", "its message"),
            _c("controller_flags", "text", "text", "the control tick's flags with their muscles"),
        ),
    }
    if stim_channels:
        extra["stim/commands"] = (
            _c("command_seq", "i8", "index", "the governor's command number"),
            _c("requested_us", "f8", "µs", "requested pulse width per channel (pulse-width modulation; NaN else)",
               "stim"),
            _c("fault_kind", "label", "label", "fault this command raised in the governor ('' = none)"),
        )
        extra["stim/acks"] = (
            _c("write_start_s", "f8", "s", "host time the governor's writer handed the setpoints to the driver"),
            _c("write_end_s", "f8", "s", "host time the driver returned (the device's ack, or the error)"),
            _c("command_t_host_s", "f8", "s", "host time of the command these setpoints came from (NaN unknown)"),
            _c("error", "text", "text", "the driver's error ('' = acknowledged)"),
            _c("written_ma", "f8", "mA", "current per channel the driver was asked to write, also when the write "
                                         "failed part-way (the device may have received some of it)", "stim"),
        )
    tables = {"session/retares": (
        _c("frame_index", "i8", "index", "sensor frame (frame_index of sensor/samples) from which this offset "
                                         "converted counts to N (a re-tare during the session, key r)"),
        _c("offset_counts", "f8", "counts", "the new unloaded offset, tangential and radial", 2),
        _c("drift_n", "f8", "N", "its drift from the calibration record's offset, tangential and radial", 2),
    )}
    if emg_names:
        tables["session/emg_batches"] = (
            _c("first_chunk", "i8", "index", "row of emg/chunks of the batch's first chunk"),
            _c("n_chunks", "i8", "count", "consecutive chunks the pipeline processed as one block"),
        )
        tables["session/pulse_trains"] = (
            _c("first_chunk", "i8", "index", "row of emg/chunks from which this blanking schedule applied"),
            _c("blank_t0_s", "f8", "s", "first stimulation pulse of the train then in force (pulses every "
                                        "1/frequency_hz of the profile); NaN = no stimulation"),
        )
        tables["session/mvc_levels"] = (
            _c("first_chunk", "i8", "index", "row of emg/chunks from which these MVC levels normalised the EMG "
                                             "(an MVC step at session start; before: the profile's)"),
            _c("mvc_v", "f8", "V", "MVC level (envelope volts at maximal voluntary contraction) per channel", "emg"),
        )
    return RecordingLayout(tuple(emg_names), tuple(stim_channels), tuple(muscles), extra_columns=extra,
                           extra_tables=tables)


def tick_flag_bits(flags_text: str) -> int:
    bits = 0
    for part in flags_text.split(","):
        name = part.split(":", 1)[0]
        if name in TICK_FLAG_NAMES:
            bits |= 1 << TICK_FLAG_NAMES.index(name)
    return bits


class SessionSink:
    """Queue the session's records on a SessionRecorder (never blocks).

    Parameters
    ----------
    recorder : SessionRecorder (opened)
    modulation : {"current", "pulse_width"}
    injector : FaultInjector
        Point ``recorder``: the sink raises (tests of the recorder-fault path).
    """

    def __init__(self, recorder, modulation: str = "current", injector=None):
        self.recorder = recorder
        self.modulation = modulation
        self.injector = injector
        self.ticks = 0
        self.commands = 0
        self.acks = 0
        self.emg_chunks = 0

    def _inject(self, t):
        if self.injector is not None and self.injector.check("recorder", t) is not None:
            from alfs.session.faults import InjectedFault
            raise InjectedFault("injected recorder failure")

    def frame(self, rx) -> None:
        self.recorder.sensor_frame(rx)

    def emg(self, samples_v, lsl_time_s, t_host_s, rx_host_s, clock_offset_s) -> None:
        self.recorder.emg_chunk(samples_v, lsl_time_s, t_host_s, rx_host_s, clock_offset_s)
        self.emg_chunks += 1

    def emg_batch(self, first_chunk: int, n_chunks: int) -> None:
        self.recorder.append("session/emg_batches", first_chunk=first_chunk, n_chunks=n_chunks)

    def mvc_levels(self, first_chunk: int, mvc_v) -> None:
        self.recorder.append("session/mvc_levels", first_chunk=first_chunk, mvc_v=list(mvc_v))

    def retare(self, frame_index: int, offset_counts, drift_n) -> None:
        self.recorder.append("session/retares", frame_index=frame_index, offset_counts=list(offset_counts),
                             drift_n=list(drift_n))

    def pulse_train(self, first_chunk: int, blank_t0_s: float) -> None:
        self.recorder.append("session/pulse_trains", first_chunk=first_chunk, blank_t0_s=blank_t0_s)

    def tick(self, d, frame_index: int, compute_s: float, in_push: bool = False) -> None:
        self._inject(d.t_decision_s)
        bad = ",".join(f"{m}:{b}" for m, b in zip(self.recorder.layout.muscles, d.emg_bad) if b)
        self.recorder.append(
            "pipeline/ticks", tick_index=d.tick, t_host_s=d.t_decision_s, sample_t_host_s=d.t_host_s,
            chip=0 if not d.fault_kind or math.isfinite(d.tangential_n) else -1, seq=d.seq, phase_pct=d.phase_pct,
            phase_confidence=d.confidence, cycle_period_s=d.period_s, in_push=in_push,
            required_activation=d.required, voluntary_activation=d.voluntary, fused_activation=d.target,
            tick_flags=tick_flag_bits(d.controller_flags), compute_s=compute_s, frame_index=frame_index,
            rx_host_s=d.rx_host_s, t_device_s=d.t_device_s, tangential_n=d.tangential_n, radial_n=d.radial_n,
            moment_nm=d.moment_nm, phase_state=d.phase_state[:32], phase_event=d.phase_event[:32],
            gated=d.gated[:32], emg_bad=bad, emg_samples=d.emg_samples, fault_kind=d.fault_kind[:32],
            fault_message=d.fault_message, controller_flags=d.controller_flags)
        if math.isfinite(d.tangential_raw_n):
            self.recorder.append("forces/samples", t_host_s=d.t_host_s, chip=0, seq=d.seq,
                                 tangential_n=d.tangential_raw_n, radial_n=d.radial_raw_n,
                                 tangential_filtered_n=d.tangential_n, radial_filtered_n=d.radial_n,
                                 moment_nm=d.moment_nm)
        self.ticks += 1

    def envelope(self, emg_state) -> None:
        """The EMG state a tick used (emg/envelopes: one row per update the pipeline used)."""
        if emg_state is None or not emg_state.samples:
            return
        self.recorder.append("emg/envelopes", t_host_s=emg_state.t_last_sample_s, envelope_v=emg_state.envelope_v,
                             envelope_mvc=emg_state.envelope_mvc, blanked=False)

    def command(self, tick_index: int, cmd) -> None:
        """One GovernedCommand."""
        gov = cmd.governed
        if self.modulation == "current":
            req_ma, req_us = list(cmd.requested), [math.nan] * len(gov)
        else:
            req_ma, req_us = [s.current_ma for s in gov], list(cmd.requested)
        self.recorder.append(
            "stim/commands", tick_index=tick_index, t_host_s=cmd.t_gov_s, requested_ma=req_ma,
            governed_ma=[s.current_ma for s in gov], pulse_width_us=[s.pulse_width_us for s in gov],
            clamp_code=_clamp_codes(cmd), state=cmd.state.value[:32], command_seq=cmd.seq, requested_us=req_us,
            fault_kind=(cmd.fault.kind.value if cmd.fault is not None else "")[:32])
        self.commands += 1

    def write(self, w, tick_index: int, command_t_s: float) -> None:
        """One driver write (alfs.session.stim_tap.WriteRecord): a stim/acks row, ok False for an error."""
        sp = w.ack.setpoints if w.ack is not None else w.setpoints
        t_ack = w.ack.t_host_s if w.ack is not None else w.t_end_s
        self.recorder.append(
            "stim/acks", t_host_s=t_ack, tick_index=tick_index,
            acknowledged_ma=[s.current_ma if w.ack is not None else math.nan for s in sp],
            pulse_width_us=[s.pulse_width_us if w.ack is not None else math.nan for s in sp], ok=w.ack is not None,
            latency_s=t_ack - command_t_s, write_start_s=w.t_start_s, write_end_s=w.t_end_s,
            command_t_host_s=command_t_s, error=w.error, written_ma=[s.current_ma for s in w.setpoints])
        self.acks += 1

    def event(self, kind: str, code: str, message: str, source: str, t_s: float) -> None:
        self.recorder.event(kind, code[:32], message, source=source[:32], t_host_s=t_s)


#: Codes of stim/commands.clamp_code (file attribute ``clamp_codes``).
CLAMP_CODES = {"": 0, "max_comfortable": 1, "charge": 2, "device": 3, "ramp": 4, "slew": 5, "below_device_min": 6}


def _clamp_codes(cmd) -> list:
    codes = [0] * len(cmd.channels)
    index = {ch: i for i, ch in enumerate(cmd.channels)}
    for c in cmd.clamps:
        i = index.get(c.channel)
        if i is not None and codes[i] == 0:
            codes[i] = CLAMP_CODES.get(c.reason, 7)
    return codes
