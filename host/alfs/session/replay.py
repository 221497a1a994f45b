"""`alfs replay SESSION.h5`: the recorded raw inputs through the same pipeline, offline.

What the live loop fed the pipeline is all in the recording (docs/session.md, "Replay"): every sensor frame
in arrival order with its device time, mapped host time and arrival time (sensor/*), the decision time of
each tick and the EMG samples processed before it (pipeline/ticks), every EMG chunk with its arrival time
and samples (emg/chunks, emg/samples, in volts as float32: the live pipeline processed exactly these
values) and how the loop batched them (session/emg_batches), the artefact-blanking schedule in force for
each batch (session/pulse_trains), the settings,
profile, re-tared calibration and measured rates the pipeline was built with (attributes), and the fault
plan with the session's start (for injected faults). `replay` rebuilds the pipeline with
`alfs.session.build.build_pipeline` and feeds those inputs in the live order. With the recorded settings the
decisions (phase, confidence, period, required / voluntary / fused activations, requested intensities, gating,
faults) are reproduced exactly (bit for bit; tested). With other settings (``--fusion``, ``--lead-ms``,
``--assist-gain``, ``--set section.key=value``) the same inputs show what would have changed.

The governor is re-run too (`alfs.session.governor_replay`): a real `Governor` on a clock that returns the
recorded instants of the arm/resume events and of each command, given the replayed targets; with the recorded
settings its governed intensities equal the recorded ones exactly (compared as ``governed_ma``,
``governed_pulse_width_us`` and ``governor_state``), with others they are what the person would have received.
Recordings made before the limits were recorded (no ``stimulator_limits`` attribute) are not re-run.
"""
from __future__ import annotations

import json
import logging
import math
from dataclasses import dataclass, field

import numpy as np

from alfs.errors import ConfigError, RecordingFormatError

log = logging.getLogger(__name__)

#: Injection points that act inside the pipeline (replayed); the others act before the recording (their
#: effect is in the data already) or on the loop's timing.
PIPELINE_POINTS = ("force", "tick", "controller_nan", "emg")


@dataclass
class ReplayResult:
    """Replayed decisions next to the recorded ones."""

    decisions: list
    recorded: dict
    settings: object
    changed: dict
    n_ticks: int = 0
    mismatches: dict = field(default_factory=dict)
    tables_note: str = ""

    @property
    def exact(self) -> bool:
        return self.n_ticks == len(self.recorded.get("tick_index", ())) and not any(self.mismatches.values())

    def array(self, name: str) -> np.ndarray:
        return np.array([getattr(d, name) for d in self.decisions])


def _same(a, b) -> np.ndarray:
    """Elementwise exact equality, NaN equal to NaN; rows of arrays compared whole."""
    a = np.asarray(a)
    b = np.asarray(b)
    if a.dtype.kind in "fc" or b.dtype.kind in "fc":
        a = a.astype(float)
        b = b.astype(float)
        eq = (a == b) | (np.isnan(a) & np.isnan(b))
    else:
        eq = a == b
    return eq.reshape(len(eq), -1).all(axis=1) if eq.ndim > 1 else eq


def load_inputs(r):
    """Everything the pipeline was fed, from an open recording."""
    from alfs.recording.schema import frame_classes, frame_table_name

    idx = []
    for cls in frame_classes():
        t = r.table(frame_table_name(cls))
        if len(t):
            idx.extend(int(i) for i in t.column("frame_index"))
    idx.sort()
    frames = list(zip(idx, r.received()))
    ticks = r.table("pipeline/ticks")
    if not len(ticks):
        raise RecordingFormatError(f"{r.path}: no pipeline/ticks: not a session recording with decisions to replay")
    tk = {c: np.asarray(ticks.column(c)) for c in ticks.columns}
    ch = r.table("emg/chunks")
    chunks = {c: np.asarray(ch.column(c)) for c in ch.columns} if len(ch) else {}
    es = r.table("emg/samples")
    emg = (np.asarray(es.column("samples_v")), np.asarray(es.column("t_host_s"))) if len(es) else (None, None)
    bt = r.table("session/emg_batches")
    batches = list(zip(bt.column("first_chunk").tolist(), bt.column("n_chunks").tolist())) if len(bt) else []
    pt = r.table("session/pulse_trains")
    trains = list(zip(pt.column("first_chunk").tolist(), pt.column("blank_t0_s").tolist())) if len(pt) else []
    cm = r.table("stim/commands")
    commands = {c: np.asarray(cm.column(c)) for c in cm.columns} if len(cm) else {}
    return frames, tk, chunks, emg, trains, commands, batches


def replay(path, changes: dict | None = None, control=None):
    """Run the recording at `path` through the pipeline (module docstring).

    Parameters
    ----------
    changes : dict {(section, key): value}, optional
        Settings to change (None: the recorded settings, for an exact reproduction).
    control : ControlSetup, optional
        Tables to use (default: load_control of the settings, from the cache).

    Returns
    -------
    ReplayResult
    """
    from alfs.calibration.record import CalibrationRecord
    from alfs.protocol.frames import SampleFrame
    from alfs.recording.reader import open_recording
    from alfs.session.build import PipelineInputs, build_pipeline
    from alfs.session.control import load_control
    from alfs.session.emg_stage import NO_PULSES, PulseTrain
    from alfs.session.faults import FaultInjector, Injection
    from alfs.session.settings import SessionSettings
    from alfs.stim.profile import parse_profile

    with open_recording(path) as r:
        a = r.attrs
        for key in ("session_settings", "profile", "pipeline_inputs"):
            if not a.get(key):
                raise RecordingFormatError(f"{path}: attribute {key!r} missing: not recorded by `alfs session` "
                                           f"(nothing to replay)")
        settings = SessionSettings.from_dict(json.loads(a["session_settings"]), f"{path} (recorded settings)")
        recorded_settings = settings
        if changes:
            settings = settings.changed(changes)
        profile = parse_profile(json.loads(a["profile"]), f"{path} (recorded profile)")
        cal = a.get("calibration_record", "")
        if not cal:
            raise RecordingFormatError(f"{path}: no calibration record in the recording: nothing to replay")
        record = CalibrationRecord.from_dict(json.loads(cal), f"{path} (recorded calibration)")
        inputs = PipelineInputs.from_dict(json.loads(a["pipeline_inputs"]))
        control = control or load_control(settings)
        note = ""
        if a.get("tables_key") and getattr(control, "key", None) and a["tables_key"] != control.key:
            note = (f"the control tables differ from the session's (key {a['tables_key'][:12]} recorded, "
                    f"{control.key[:12]} now): the model or its inputs changed since")
        events = r.table("events/log").rows()
        t0 = next((e["t_host_s"] for e in events if e["code"] == "session_start"), None)
        plan = [Injection(p["point"], float(p["at_s"]), float(p["duration_s"]), float(p["value"]), p["message"])
                for p in json.loads(a.get("fault_plan", "[]") or "[]") if p.get("point") in PIPELINE_POINTS]
        injector = FaultInjector(plan)
        if t0 is not None:
            injector.set_start(float(t0))
        pipe = build_pipeline(settings, control, profile, record, inputs, injector)
        frames, tk, chunks, (emg_x, emg_t), trains, commands, batches = load_inputs(r)
        startup = int(a.get("startup_frames", 0))
        limits_json = a.get("stimulator_limits", "") or ""
        mt = r.table("session/mvc_levels")
        mvc_rows = list(zip(mt.column("first_chunk").tolist(), np.asarray(mt.column("mvc_v")).tolist())) \
            if len(mt) else []
        rt = r.table("session/retares")             # a re-tare during the session (key r), from its frame on
        retare_rows = list(zip(rt.column("frame_index").tolist(), np.asarray(rt.column("offset_counts")).tolist())) \
            if len(rt) else []
    by_frame = {int(f): i for i, f in enumerate(tk["frame_index"])}
    decisions = []
    emg_done = 0
    train_i = 0
    pulses = NO_PULSES
    freq = profile.frequency_hz

    batch_i = 0
    mvc_i = 0

    def feed_emg(upto):
        """Feed the recorded batches (as the live loop did) until `upto` samples have been processed."""
        nonlocal batch_i, emg_done, train_i, pulses, mvc_i
        while emg_done < upto and batch_i < len(batches):
            first, n_ch = batches[batch_i]
            while mvc_i < len(mvc_rows) and mvc_rows[mvc_i][0] <= first:    # an MVC step's levels, from here
                pipe.set_mvc_levels(mvc_rows[mvc_i][1])
                mvc_i += 1
            while train_i < len(trains) and trains[train_i][0] <= first:
                t0b = trains[train_i][1]
                pulses = NO_PULSES if math.isnan(t0b) else PulseTrain(t0b, freq)
                train_i += 1
            block = []
            for c in range(first, first + n_ch):
                a0 = int(chunks["first_sample"][c])
                n = int(chunks["n_samples"][c])
                block.append((emg_x[a0:a0 + n].astype(np.float64), emg_t[a0:a0 + n].astype(float),
                              float(chunks["rx_host_s"][c])))
                emg_done += n
            try:
                pipe.on_emg_batch(block, pulses)
            except Exception as exc:        # the live loop faulted here; so does the replay (and goes on)
                log.info("replay: EMG batch %d refused as live: %s", batch_i, exc)
            batch_i += 1

    retare_i = 0
    for index, rx in frames:
        f = rx.frame
        if index < startup or not isinstance(f, SampleFrame):
            continue                       # the startup checks' frames never reached the pipeline
        while retare_i < len(retare_rows) and retare_rows[retare_i][0] <= index:
            pipe.set_offset_counts(retare_rows[retare_i][1])
            retare_i += 1
        row = by_frame.get(index)
        if row is not None:
            feed_emg(int(tk["emg_samples"][row]))
            t_dec = float(tk["t_host_s"][row])
        else:
            t_dec = rx.rx_host_s           # a radial sample: the decision time is not used
        t_dev = rx.t_device_us * 1e-6 if rx.t_device_us is not None else math.nan
        t_host = rx.t_host_s if rx.t_host_s is not None else rx.rx_host_s
        d = pipe.on_sample(f.chip, f.seq, f.value, f.flags, t_dev, t_host, rx.rx_host_s, t_dec)
        if d is not None:
            decisions.append(d)
    res = ReplayResult(decisions, tk, settings, dict(changes or {}), len(decisions), tables_note=note)
    res.recorded_settings = recorded_settings
    res.commands = commands
    res.profile = profile
    if len(decisions) == len(tk["tick_index"]):
        res.mismatches = compare(decisions, tk, commands, profile)
    else:
        res.mismatches = {"tick count": abs(len(decisions) - len(tk["tick_index"]))}
    res.governor = None
    if commands and limits_json:
        from alfs.session.governor_replay import limits_from_json, replay_governor
        res.governor = replay_governor(profile, limits_from_json(limits_json),
                                       settings.stimulation.watchdog_ms / 1e3, commands, events,
                                       {d.tick: d.target for d in decisions}, pipe.muscles)
        if len(decisions) == len(tk["tick_index"]):
            res.mismatches.update(res.governor.mismatches)
    return res


COMPARED = (("phase_pct", "phase_pct"), ("confidence", "phase_confidence"), ("period_s", "cycle_period_s"),
            ("required", "required_activation"), ("voluntary", "voluntary_activation"),
            ("target", "fused_activation"), ("tangential_n", "tangential_n"), ("radial_n", "radial_n"),
            ("gated", "gated"), ("fault_kind", "fault_kind"), ("phase_event", "phase_event"),
            ("emg_samples", "emg_samples"))


def compare(decisions, tk, commands, profile) -> dict:
    """Per quantity, how many ticks differ from the recording (0 everywhere = exact)."""
    out = {}
    for attr, col in COMPARED:
        got = [getattr(d, attr) for d in decisions]
        want = tk[col]
        if attr in ("gated", "fault_kind", "phase_event"):
            got = np.array([str(g)[:32] for g in got], dtype=object)
            want = np.array([str(w) for w in want], dtype=object)
        out[col] = int(np.count_nonzero(~_same(got, want)))
    if commands and profile.modulation == "current":
        req = {int(t): row for t, row in zip(commands["tick_index"], commands["requested_ma"])}
        diff = 0
        for d in decisions:
            r = req.get(d.tick)
            if r is not None and not _same([d.requested], [r])[0]:
                diff += 1
        out["requested_ma"] = diff
    return out


def changes_summary(res: ReplayResult, muscles) -> list[str]:
    """What changed against the recording, for a person (settings replay)."""
    tk = res.recorded
    lines = []
    if res.changed:
        lines.append("changed settings: " + ", ".join(f"[{s}] {k} = {v!r}" for (s, k), v in res.changed.items()))
    else:
        lines.append("recorded settings (exact reproduction expected)")
    if res.tables_note:
        lines.append("note: " + res.tables_note)
    n = min(len(res.decisions), len(tk["tick_index"]))
    lines.append(f"ticks: {len(res.decisions)} replayed, {len(tk['tick_index'])} recorded")
    if n == 0:
        return lines
    new_t = res.array("target")[:n]
    old_t = np.asarray(tk["fused_activation"])[:n]
    new_p = res.array("phase_pct")[:n]
    old_p = np.asarray(tk["phase_pct"])[:n]
    dp = (new_p - old_p + 50.0) % 100.0 - 50.0
    ok = np.isfinite(dp)
    lines.append(f"phase: {np.count_nonzero(np.abs(dp[ok]) > 0)} ticks differ; mean shift {np.mean(dp[ok]) if ok.any() else 0:+.2f} %")
    lines.append(f"{'muscle':6s} {'mean target rec -> replay':>26s} {'ticks differing':>16s}   "
                 f"{'ch':>2s} {'mean requested rec -> replay':>30s} {'ticks stimulating rec -> replay':>32s}")
    prof = getattr(res, "profile", None)
    chans = {c.muscle: (i, c.channel) for i, c in enumerate(prof.channels)} if prof is not None else {}
    req = {int(t): row for t, row in zip(res.commands.get("tick_index", ()), res.commands.get("requested_ma", ()))}
    new_r = np.array([d.requested for d in res.decisions[:n]]) if chans else None
    for j, m in enumerate(muscles):
        a, b = old_t[:, j], new_t[:, j]
        line = f"{m:6s} {np.mean(a):13.3f} -> {np.mean(b):6.3f} {np.count_nonzero(a != b):16d}   "
        if m in chans and req:
            i, ch = chans[m]
            old_r = np.array([req.get(d.tick, [np.nan] * len(chans))[i] for d in res.decisions[:n]], float)
            nr = new_r[:, i]
            line += (f"{ch:2d} {np.nanmean(old_r):17.1f} -> {np.mean(nr):5.1f} {prof.unit:3s} "
                     f"{np.count_nonzero(old_r > 0):18d} -> {np.count_nonzero(nr > 0):5d}")
        lines.append(line)
    g = getattr(res, "governor", None)
    if g is not None and g.mismatches:
        lines.append(f"governor re-run on the recorded command times: {g.mismatches['governed_ma']} of "
                     f"{len(g.states)} commands govern other intensities than recorded")
    if not res.changed:
        lines.append("exact: " + ("yes, every compared quantity of every tick is identical" if res.exact else
                                  "NO: " + ", ".join(f"{k} differs in {v} ticks" for k, v in res.mismatches.items() if v)))
    return lines


def parse_set(items) -> dict:
    """``section.key=value`` strings (values as TOML: 1.0, "text", true) -> {(section, key): value}."""
    import tomllib
    out = {}
    for it in items or ():
        if "=" not in it or "." not in it.split("=", 1)[0]:
            raise ConfigError(f"--set {it!r}: expected section.key=value (e.g. phase.lead_ms=60)")
        k, v = it.split("=", 1)
        sec, key = k.strip().split(".", 1)
        try:
            val = tomllib.loads(f"x = {v.strip()}")["x"]
        except tomllib.TOMLDecodeError:
            val = v.strip()
        out[(sec, key)] = val
    return out
