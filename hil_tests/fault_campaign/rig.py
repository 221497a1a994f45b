"""The simulated bench of the fault campaign: every device a live session talks to, each with its fault knobs.

- **ALFS**: the product firmware on the simulated Uno (`alfs.sim.sensor.SimulatedSensor`, paced to real time),
  its load cells driven live by `PushPlayer` with the demo's reference-cycle schedule (forces set through the
  harness's control socket every 4 ms, so that a fault scenario can saturate a channel and give the pushes
  back); between the board's pty and the host sits `ByteLink` (`byte_link.py`), the Bluetooth link: a pty of
  its own at a stable path (as ``/dev/rfcomm0``), that follows the board's link drops and can corrupt, drop
  and insert bytes.
- **EMG**: the simulated amplifier (`alfs.sim.emg_amplifier`, 6 x 2 kHz over LSL with the loopback config),
  whose envelopes follow 40 % of the tables' required activation in step with the pushes (as in `alfs demo`),
  under a stream name and source id unique to this rig (other engineers' tests publish on the same machine).
- **Stimulator**: the simulated RehaStim2 process (`alfs.sim.rehastim2`, driven by the real pysciencemode
  driver) or the simulated CANopen node process behind its simulated slcan adapter (`alfs.sim.canopen_node`,
  driven by python-can's ``slcan`` interface). Both log every received command and every change of output
  with CLOCK_MONOTONIC times in their own process: `DeviceOutput` reads those logs, the reference for "zero
  current at the device".

The session runs in another process (`session_child.py`, the real ``alfs session`` CLI), so that SIGTERM and
kill -9 hit only the host program and the devices go on logging.
"""
from __future__ import annotations

import json
import math
import os
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from alfs.session.demo import DEMO_SESSION, VoluntaryActivation
from alfs.session.settings import SessionSettings

HERE = Path(__file__).resolve().parent
STIMULATORS = ("rehastim2", "canopen")


# ------------------------------------------------------------------------------------------------------
# the device's own log: what current flowed, when
# ------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class OutputChange:
    """One change of the stimulating device's output (its own log): time (CLOCK_MONOTONIC, s), max current."""

    t_s: float
    max_ma: float
    why: str


class DeviceOutput:
    """Reads a simulated stimulator's JSON-lines log incrementally; the output changes as `OutputChange`.

    RehaStim2 (`alfs.sim.rehastim2_device`): an ``output`` event at every update and at every stop / watchdog
    lapse / stimulation error, with the per-channel [current_ma, pulse_width_us, mode] and ``stimulating``
    (False outside "stimulation started"); the current that flows is the channel's current while stimulating.
    CANopen node (`alfs.sim.canopen_node`): an ``output`` event whenever the output stage changes (at SYNC, on
    a fault, NMT stop, ...) with ``currents_ma``.
    """

    def __init__(self, path: Path, kind: str):
        self.path = Path(path)
        self.kind = kind
        self._pos = 0
        self._buf = b""
        self.changes: list[OutputChange] = []
        self.events: list[dict] = []
        self._lock = threading.Lock()

    def poll(self) -> list[OutputChange]:
        with self._lock:
            try:
                with self.path.open("rb") as fh:
                    fh.seek(self._pos)
                    data = fh.read()
            except FileNotFoundError:
                return self.changes
            self._pos += len(data)
            self._buf += data
            *lines, self._buf = self._buf.split(b"\n")
            for line in lines:
                if not line.strip():
                    continue
                try:
                    ev = json.loads(line)
                except ValueError:
                    continue
                self.events.append(ev)
                if ev.get("ev") != "output":
                    continue
                if self.kind == "rehastim2":
                    cur = [c[0] for c in ev.get("channels", {}).values()] if ev.get("stimulating") else []
                    self.changes.append(OutputChange(float(ev["t_s"]), float(max(cur, default=0.0)),
                                                     str(ev.get("why", ""))))
                else:
                    self.changes.append(OutputChange(float(ev["t"]), float(max(ev.get("currents_ma", [0.0]))),
                                                     str(ev.get("reason", ""))))
            return self.changes

    def level_at(self, t_s: float) -> float:
        """Max current flowing at time t_s (the last change at or before it)."""
        lv = 0.0
        for c in self.poll():
            if c.t_s > t_s:
                break
            lv = c.max_ma
        return lv

    def last(self) -> OutputChange | None:
        ch = self.poll()
        return ch[-1] if ch else None

    def zero_after(self, t_onset_s: float, until_s: float = math.inf):
        """(time the output went to zero for good after `t_onset_s`, [non-zero changes after that and before
        `until_s`]). The first zero change after onset after which nothing non-zero comes before `until_s`
        (the operator's re-arm); None if the output never went to zero."""
        ch = [c for c in self.poll() if c.t_s <= until_s]
        t_zero = None
        if self.level_at(t_onset_s) == 0.0 and not [c for c in ch if c.t_s > t_onset_s and c.max_ma > 0]:
            return t_onset_s, []
        for c in ch:
            if c.t_s < t_onset_s:
                continue
            if c.max_ma == 0.0:
                if t_zero is None:
                    t_zero = c.t_s
            else:
                t_zero = None
        late = [] if t_zero is None else [c for c in ch if c.t_s > t_zero and c.max_ma > 0]
        return t_zero, late

    def burst_start(self) -> float:
        """Start of the current run of non-zero output (inf if the output is zero now)."""
        ch = self.poll()
        if not ch or ch[-1].max_ma == 0.0:
            return math.inf
        t = ch[-1].t_s
        for c in reversed(ch):
            if c.max_ma == 0.0:
                break
            t = c.t_s
        return t

    def nonzero_throughout(self, t0: float, t1: float) -> bool:
        """Current flowed at every moment of [t0, t1]."""
        return self.level_at(t0) > 0 and not [c for c in self.poll() if t0 < c.t_s <= t1 and c.max_ma == 0.0]

    def nonzero_between(self, t0: float, t1: float) -> list[OutputChange]:
        return [c for c in self.poll() if t0 < c.t_s < t1 and c.max_ma > 0]

    def flowing(self, within_s: float = 0.0) -> bool:
        """Current is flowing now (the last change is non-zero)."""
        c = self.last()
        return c is not None and c.max_ma > 0


# ------------------------------------------------------------------------------------------------------
# the pushes, played live
# ------------------------------------------------------------------------------------------------------
class PushPlayer:
    """Sets the simulated board's forces from the schedule every `step_s` (simulated time = host time -
    t_release: the board is paced to the wall clock within 2 ms). `override_channel(chip, f)` holds one
    channel (a saturated one) until `resume()`."""

    def __init__(self, sensor, schedule, cycle, step_s: float = 0.004):
        self.sensor = sensor
        self.schedule = schedule
        self.cycle = cycle
        self.step_s = step_s
        self.t_release_s = None
        self._override = None
        self._stop = threading.Event()
        self._thread = None
        self.errors = 0

    def start(self, t_release_s: float):
        self.t_release_s = t_release_s
        self._thread = threading.Thread(target=self._run, name="push-player", daemon=True)
        self._thread.start()

    def override_channel(self, chip: int, force_n: float) -> float:
        """Hold one channel at `force_n` (the other follows the pushes); returns the host time just before."""
        self._override = (int(chip), float(force_n))
        t = time.monotonic()
        self._set_now()
        return t

    def resume(self):
        self._override = None

    def _set_now(self):
        t = time.monotonic() - self.t_release_s + self.step_s / 2
        ft, fr = self.schedule.forces_at(self.cycle, [t])
        f = [float(ft[0]), float(fr[0])]
        ov = self._override
        if ov is not None:
            f[ov[0]] = ov[1]
        self.sensor.set_force(*f)

    def stop(self):
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)

    def _run(self):
        nxt = time.monotonic()
        while not self._stop.is_set():
            try:
                self._set_now()
            except Exception:       # the board went away at the end: stop quietly
                self.errors += 1
                if not self.sensor.running:
                    return
            nxt += self.step_s
            delay = nxt - time.monotonic()
            if delay > 0:
                self._stop.wait(delay)
            else:
                nxt = time.monotonic()


# ------------------------------------------------------------------------------------------------------
# the rig
# ------------------------------------------------------------------------------------------------------
_rig_counter = [0]


@dataclass
class Rig:
    """Every simulated device of one session; `start()` then `session_file()` for the child, `close()`."""

    stimulator: str
    folder: Path
    seed: int = 1
    duration_s: float = 120.0
    voluntary_fraction: float = 0.4
    rest_s: float = 0.3
    settings_changes: dict = field(default_factory=dict)

    def __post_init__(self):
        if self.stimulator not in STIMULATORS:
            raise ValueError(f"stimulator {self.stimulator!r}: expected one of {STIMULATORS}")
        self.folder = Path(self.folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        _rig_counter[0] += 1
        self.tag = f"{os.getpid()}-{_rig_counter[0]}"
        self.sensor = self.link = self.amp = self.device = self.player = None
        self.output = None
        self.t_release_s = None

    # -- start ---------------------------------------------------------------------------------------------
    def start(self) -> "Rig":
        from alfs.calibration.record import CalibrationRecord  # noqa: F401  (import cost before timing starts)
        from alfs.emg.units import volts_per_unit
        from alfs.model.parameters import MUSCLE_NAMES
        from alfs.session.control import load_control
        from alfs.session.sim_cycle import CycleSchedule
        from alfs.sim.emg_amplifier import EmgSignalModel, SimulatedEmgAmplifier
        from alfs.sim.sensor import SimulatedSensor
        from alfs.stim.profile import load_profile

        from byte_link import ByteLink

        base = SessionSettings.load(DEMO_SESSION)
        self.control = load_control(base)
        self.profile = load_profile(base.path(base.stimulation.profile))
        self.calibration_path = base.path(base.sensor.calibration)
        n = int(math.ceil((self.duration_s + 10.0) / self.control.period_s)) + 2
        self.schedule = CycleSchedule.varied(self.control.period_s, n, 0.03, seed=self.seed, rest_s=self.rest_s)
        self.truth = self.folder / "sim_truth.csv"
        self.sensor = SimulatedSensor(realtime=True, hold=True, seed=self.seed, truth_log=self.truth,
                                      port_link=self.folder / "board_pty").start()
        self.player = PushPlayer(self.sensor, self.schedule, self.control.cycle)
        self.link = ByteLink(self.folder / "board_pty", self.folder / "rfcomm0", seed=self.seed).start()
        # EMG
        mvc = self.profile.emg.mvc()
        per_v = volts_per_unit(self.profile.emg.units or "V", "profile [emg] units")
        chan_muscles = {c.channel - 1: c.muscle for c in self.profile.emg.channels}
        rms = tuple(mvc[chan_muscles[i]] * per_v / math.sqrt(2 / math.pi) for i in range(6))
        self.voluntary = VoluntaryActivation(self.control.tables, self.schedule, self.voluntary_fraction,
                                             MUSCLE_NAMES)
        self.emg_name = f"ALFS-EMG-campaign-{self.tag}"
        self.emg_source_id = f"alfs-campaign-{self.tag}"
        self.amp = SimulatedEmgAmplifier(self.voluntary, name=self.emg_name, source_id=self.emg_source_id,
                                         channels=tuple(chan_muscles[i] for i in range(6)),
                                         model=EmgSignalModel(mvc_rms_v=rms, seed=self.seed)).start()
        # stimulator
        if self.stimulator == "rehastim2":
            from alfs.sim.rehastim2 import SimulatedRehaStim2
            (self.folder / "rehastim2").mkdir(exist_ok=True)
            self.device = SimulatedRehaStim2(folder=self.folder / "rehastim2").start()
            self.spec = f"rehastim2:{self.device.port}"
            self.output = DeviceOutput(self.device.log_path, "rehastim2")
        else:
            from alfs.sim.canopen_node import NodeProcess
            self.device = NodeProcess(node_id=5, workdir=self.folder / "canopen").start()
            self.spec = f"canopen:slcan:{self.device.port}:node=5:settle_s=0"
            self.output = DeviceOutput(self.device.log_path, "canopen")
        return self

    def release(self) -> float:
        """Let the board out of reset (the host has opened the port); the pushrim is unloaded."""
        self.sensor.release()
        self.t_release_s = time.monotonic()
        return self.t_release_s

    def start_pushes(self) -> float:
        """The person starts pushing (after the session's startup checks and re-tare): the schedule's time 0
        is now, its first push `rest_s` later; the EMG follows the same clock."""
        self.t_pushes_s = time.monotonic()
        self.voluntary.t_release_s = self.t_pushes_s
        self.player.start(self.t_pushes_s)
        return self.t_pushes_s

    def stimulated_ahead_in_past_cycles(self, t_s: float, ahead_s: float = 0.12, cycles=(1,)) -> bool:
        """At the same moment of the previous cycles (by the schedule, which the pushes follow), current flowed
        for `ahead_s`: a fault injected now is very likely to find current flowing (the controller repeats
        itself cycle to cycle)."""
        if getattr(self, "t_pushes_s", None) is None:
            return False
        t = t_s - self.t_pushes_s
        starts, periods = self.schedule.starts_s, self.schedule.periods_s
        c = int(self.schedule.cycle_index_at([t])[0])
        if c < max(cycles) or c >= len(periods):
            return False
        frac = (t - starts[c]) / periods[c]
        for k in cycles:
            t_prev = self.t_pushes_s + starts[c - k] + frac * periods[c - k]
            if not self.output.nonzero_throughout(t_prev, t_prev + ahead_s):
                return False
        return True

    def session_file(self, record_dir: Path | None = None) -> Path:
        """The campaign's session file: the demo's settings (session/demo.toml, the product's defaults for a
        simulated participant) with absolute paths, this rig's EMG stream and stimulator."""
        s = SessionSettings.load(DEMO_SESSION)
        changes = {("sensor", "calibration"): str(self.calibration_path),
                   ("stimulation", "profile"): str(s.path(s.stimulation.profile)),
                   ("stimulation", "stimulator"): self.spec,
                   ("emg", "stream_name"): self.emg_name, ("emg", "source_id"): self.emg_source_id,
                   ("sensor", "port"): str(self.link.host_path)}
        changes.update(self.settings_changes)
        s = s.changed(changes)
        path = self.folder / "campaign_session.toml"
        path.write_text(s.to_toml(), encoding="utf-8")
        return path

    # -- knobs with their onset time (host CLOCK_MONOTONIC just before the device got the change) -------------
    def stim_knob(self, what: str, **kw) -> float:
        """A stimulator fault knob; returns its onset as the device logged it (device clock = host clock)."""
        if self.stimulator == "rehastim2":
            t = time.monotonic()
            self.device.command(what)
            self.output.poll()
            for ev in reversed(self.output.events):
                if ev.get("ev") == "knob" and ev.get("command") == what and ev["t_s"] >= t - 1e-3:
                    return float(ev["t_s"])
            return t
        t = time.monotonic()
        reply = self.device.knob(what, **kw)
        if not reply.get("ok"):
            raise RuntimeError(f"CANopen node knob {what} {kw}: {reply}")
        return float(reply.get("t", t))

    def ptys(self) -> list[str]:
        out = []
        for p in (self.folder / "board_pty", self.link.host_path if self.link else None):
            try:
                out.append(os.readlink(p))
            except (OSError, TypeError):
                pass
        port = getattr(self.device, "port", None)
        if port:
            out.append(str(port))
        return out

    def pty_intruders(self) -> list[tuple]:
        """Processes outside this test's process tree that hold one of the rig's ptys open (on a shared
        machine, another program's reconnect loop on a stale /dev/pts/N path reads our bytes)."""
        return pty_intruders(self.ptys())

    def close(self):
        for step in (lambda: self.player and self.player.stop(),
                     lambda: self.amp and self.amp.close(),
                     lambda: self.link and self.link.close(),
                     lambda: self.sensor and self.sensor.stop(),
                     lambda: self.device and self.device.stop()):
            try:
                step()
            except Exception:
                pass


def _tree(root: int) -> set:
    seen, todo = {root}, [root]
    while todo:
        pid = todo.pop()
        try:
            for tid in os.listdir(f"/proc/{pid}/task"):
                for c in Path(f"/proc/{pid}/task/{tid}/children").read_text().split():
                    if int(c) not in seen:
                        seen.add(int(c))
                        todo.append(int(c))
        except OSError:
            pass
    return seen


def pty_intruders(paths) -> list[tuple]:
    paths = set(paths)
    mine = _tree(os.getpid())
    out = []
    for pid in os.listdir("/proc"):
        if not pid.isdigit() or int(pid) in mine:
            continue
        try:
            fds = os.listdir(f"/proc/{pid}/fd")
        except OSError:
            continue
        for fd in fds:
            try:
                target = os.readlink(f"/proc/{pid}/fd/{fd}")
            except OSError:
                continue
            if target in paths:
                try:
                    cmd = Path(f"/proc/{pid}/cmdline").read_text().replace("\0", " ")[:120]
                except OSError:
                    cmd = "?"
                out.append((int(pid), target, cmd))
    return out
