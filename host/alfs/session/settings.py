"""The session file: TOML, versioned, every field checked (docs/session.md lists them all).

A session file says how one person's session runs: the sensor and its calibration, the force filter,
the phase estimator's settings (lead time...), the fusion of required and voluntary activations, the EMG
stream to use and what to do when it goes stale or flat, the inputs of the control tables and the
stimulation profile and stimulator. Paths are relative to the session file. Unknown keys are refused
(a typo must not silently fall back to a default on a stimulation setting).

`SessionSettings.to_dict()` is what the recording stores (attribute ``session_settings``), and
`SessionSettings.from_dict()` reads it back, so `alfs replay` runs with exactly the recorded settings.
"""
from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path

from alfs.errors import ConfigError

FORMAT = "alfs-session"
VERSION = 1
FUSIONS = ("assist_as_needed", "full")
EMG_POLICIES = ("fault", "zero", "required")


@dataclass(frozen=True)
class SensorSettings:
    """The ALFS: port, calibration record (path), re-tare at start, the rim radius for the moment.

    Attributes
    ----------
    port : str
        Serial port or pyserial URL (``/dev/rfcomm0``); the CLI's ``--port`` overrides it.
    calibration : str
        Calibration record (``alfs calibrate``); "" = none (refused unless ``--no-stimulation``).
    retare : bool
        Re-tare at start (the lever must be unloaded for about a second), as ``alfs stream --calibration``.
    rim_radius_m : float
        Pushrim radius: moment = tangential force x radius (paper section 2.5). 0.27 m = the reference
        cycle's (24-inch wheel).
    """

    port: str = ""
    calibration: str = ""
    retare: bool = True
    rim_radius_m: float = 0.27


@dataclass(frozen=True)
class ForceSettings:
    """Force filter and staleness.

    Attributes
    ----------
    cutoff_hz : float
        Causal 4th-order Butterworth low-pass (paper section 2.5: 7 Hz, after its ref. 57).
    stale_ms : float
        No sample of either chip for this long (host arrival time) = stale force: fault. The HX711 runs at
        80-95 Hz (10.5-12.5 ms); 100 ms is 8 missed samples.
    """

    cutoff_hz: float = 7.0
    stale_ms: float = 100.0


@dataclass(frozen=True)
class PhaseSettings:
    """Phase estimator (alfs.session.phase).

    Attributes
    ----------
    lead_ms : float
        The phase is estimated this far ahead of the decision time, so that stimulation anticipates the
        electromechanical delay (EMD) and the stimulator's latency. 80 ms: surface-FES EMD of the upper
        arm is 40-100 ms (e.g. biceps ~50-70 ms) plus 10-25 ms of stimulator update.
    on_threshold_nm, hysteresis_nm, min_push_s, min_recovery_s : float
        The push detector (alfs.signals.cycles.PushDetectorConfig; 1 N m = paper section 2.5).
    cycles_for_period : int
        The period is the median of the last this-many cycles.
    min_confidence : float
        Below this phase confidence, stimulation targets are zero (no guessing of the phase).
    max_period_change : float
        A cycle longer or shorter than the period estimate by more than this fraction breaks the rhythm.
    stop_after_periods : float
        No push onset for this many periods: the person stopped (phase unknown, confidence 0).
    min_period_s, max_period_s : float
        Plausible cycle durations; outside, the rhythm is restarted. Everyday propulsion runs at about
        0.8-1.3 s per cycle (Boninger et al. 2002, Arch Phys Med Rehabil 83:718).
    """

    lead_ms: float = 80.0
    on_threshold_nm: float = 1.0
    hysteresis_nm: float = 0.2
    min_push_s: float = 0.15
    min_recovery_s: float = 0.1
    cycles_for_period: int = 3
    min_confidence: float = 0.5
    max_period_change: float = 0.25
    stop_after_periods: float = 1.5
    min_period_s: float = 0.4
    max_period_s: float = 3.0


@dataclass(frozen=True)
class ControlSettings:
    """Fusion of the controller's required activations with the measured voluntary ones.

    Attributes
    ----------
    fusion : {"assist_as_needed", "full"}
        assist_as_needed: target = assist_gain x (required - voluntary), clipped to [0, 1];
        full: target = required.
    assist_gain : float
        Gain of the deficit (0..2).
    unstimulated : list of str
        Muscles the controller drives that the profile deliberately has no channel for (otherwise such a
        muscle stops the session at start: "profile missing a muscle the controller drives").
    voluntary : {"phase_profile", "instant"}
        assist_as_needed's voluntary activation at the target phase: "phase_profile" (default) reads it from
        the person's voluntary activation over the last cycles at that phase (alfs.session.fusion.
        VoluntaryProfile: required and voluntary then refer to the same moment); "instant" takes the
        envelope now (it lags the target phase by lead + envelope delay, ~150 ms).
    force_correction : {"aligned", "raw"}
        The measured force the control tick's J^T correction gets: "aligned" (default) carries the person's
        deviation from the reference force to the target phase (alfs.session.pipeline); "raw" passes the
        filtered force as measured (it is ~150 ms older than the target phase).
    """

    fusion: str = "assist_as_needed"
    assist_gain: float = 1.0
    unstimulated: tuple = ()
    voluntary: str = "phase_profile"
    force_correction: str = "aligned"


@dataclass(frozen=True)
class EmgSettings:
    """The EMG stream (LSL) and the policy for stale or flat EMG.

    Attributes
    ----------
    enabled : bool
        False: no EMG at all (only with fusion "full").
    stream_name, source_id, host : str
        LSL selection: name and source_id are required; host (the outlet's hostname) narrows it further.
        Anyone on the network can publish an outlet with the same name: the source_id is what tells
        the amplifier apart, and an ambiguous match is refused.
    rate_hz : float
        The amplifier's nominal rate (checked against the stream's before the first tick).
    channels : int
        Channels of the stream; 0 = the highest channel of the profile's EMG map.
    timeout_s : float
        How long to look for the stream at start.
    stale_ms : float
        No EMG chunk for this long (host arrival time) = stale EMG.
    flat_window_s, flat_threshold_uv : float
        A channel whose raw peak-to-peak over the last window is below the threshold is flat (electrode
        off, amplifier channel dead). Surface EMG at rest still shows 5-20 uV p-p of noise.
    blanking_ms : float
        Raw EMG is held for this long after each stimulation pulse (artefact blanking; 0 = off).
    batch_ms : float
        The loop gives the EMG to the pipeline in batches of this much signal (the filters' per-call cost
        dominates small chunks). With voluntary = "phase_profile" the envelope serves the next cycles, so
        100 ms costs nothing in timing; with "instant", lower it.
    policy : {"fault", "zero", "required"}
        Stale or flat EMG: "fault" (default): zero stimulation and a latched fault; "zero": zero the
        affected muscles' targets while it lasts (an event each time); "required": stimulate the affected
        muscles' required activation (as fusion "full") while it lasts (an event each time).
    """

    enabled: bool = True
    stream_name: str = "ALFS-EMG"
    source_id: str = ""
    host: str = ""
    rate_hz: float = 2000.0
    channels: int = 0
    timeout_s: float = 5.0
    stale_ms: float = 250.0
    flat_window_s: float = 0.5
    flat_threshold_uv: float = 1.0
    blanking_ms: float = 10.0
    batch_ms: float = 100.0
    policy: str = "fault"


@dataclass(frozen=True)
class TablesSettings:
    """Inputs of the precomputed control tables (cached on disk keyed by them).

    Attributes
    ----------
    cycle : str
        "default" (the embedded reference cycle of alfs.control) or a CSV path (reference_cycle format).
    objective : {"forces", "activations"}
    force_bound : {"hill", "paper"}
    cache_dir : str
        Where built tables are cached ("" = the user cache, ~/.cache/alfs/tables).
    """

    cycle: str = "default"
    objective: str = "activations"
    force_bound: str = "hill"
    cache_dir: str = ""


@dataclass(frozen=True)
class StimulationSettings:
    """Stimulation profile and stimulator.

    Attributes
    ----------
    profile : str
        Stimulation profile (alfs.stim.profile TOML): channels, muscles, thresholds, caps, EMG map.
    stimulator : str
        Spec string (``rehastim2:/dev/ttyUSB0``, ``canopen:slcan:/dev/ttyACM0:node=5``, ``sim``).
    watchdog_ms : float
        The governor zeroes the stimulator when no command came for this long; 10..250 ms (the governor's
        `MAX_WATCHDOG_S`: never longer, issue 9), checked here so that the file and key are named before
        any device is opened.
    """

    profile: str = ""
    stimulator: str = ""
    watchdog_ms: float = 100.0


_SECTIONS = {"sensor": SensorSettings, "force": ForceSettings, "phase": PhaseSettings,
             "control": ControlSettings, "emg": EmgSettings, "tables": TablesSettings,
             "stimulation": StimulationSettings}


@dataclass(frozen=True)
class SessionSettings:
    """A whole session file. `base_dir` resolves relative paths (the file's folder)."""

    sensor: SensorSettings = field(default_factory=SensorSettings)
    force: ForceSettings = field(default_factory=ForceSettings)
    phase: PhaseSettings = field(default_factory=PhaseSettings)
    control: ControlSettings = field(default_factory=ControlSettings)
    emg: EmgSettings = field(default_factory=EmgSettings)
    tables: TablesSettings = field(default_factory=TablesSettings)
    stimulation: StimulationSettings = field(default_factory=StimulationSettings)
    source: str = "<defaults>"
    base_dir: str = "."

    # -- paths ---------------------------------------------------------------------------------
    def path(self, value: str) -> Path | None:
        """A path field resolved against the session file's folder (None for "")."""
        if not value:
            return None
        p = Path(value).expanduser()
        return p if p.is_absolute() else Path(self.base_dir) / p

    # -- changes -------------------------------------------------------------------------------
    def replace(self, section: str, **changes) -> "SessionSettings":
        """A copy with fields of one section changed (checked like the file's)."""
        return self.changed({(section, k): v for k, v in changes.items()})

    def changed(self, changes: dict) -> "SessionSettings":
        """A copy with ``{(section, key): value}`` changed, checked once all are applied (the CLI's
        overrides, replay's --fusion/--lead-ms). Unknown sections or keys raise ConfigError."""
        out = self
        for (section, key), value in changes.items():
            if section not in _SECTIONS or key not in {f.name for f in fields(_SECTIONS[section])}:
                raise ConfigError(f"{self.source}: no setting [{section}] {key}")
            default = getattr(_SECTIONS[section](), key)
            value = _coerce(self.source, section, key, value, default)
            out = dataclasses.replace(out, **{section: dataclasses.replace(getattr(out, section), **{key: value})})
        out.check()
        return out

    # -- checks --------------------------------------------------------------------------------
    def check(self) -> None:
        """Raise ConfigError naming the file and field for any value out of range."""
        src = self.source

        def bad(sec, name, expected):
            value = getattr(getattr(self, sec), name)
            raise ConfigError(f"{src}: [{sec}] {name} = {value!r}: expected {expected}")

        def positive(sec, name, lo=0.0, hi=math.inf, inclusive_lo=False):
            v = getattr(getattr(self, sec), name)
            ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) \
                and (v >= lo if inclusive_lo else v > lo) and v <= hi
            if not ok:
                rng = f"{'>=' if inclusive_lo else '>'} {lo:g}" + (f" and <= {hi:g}" if hi < math.inf else "")
                bad(sec, name, f"a number {rng}")

        positive("sensor", "rim_radius_m", 0.1, 0.5)
        positive("force", "cutoff_hz", 0.5, 30.0)
        positive("force", "stale_ms", 20.0, 2000.0)
        positive("phase", "lead_ms", 0.0, 300.0, inclusive_lo=True)
        positive("phase", "on_threshold_nm", 0.0, 20.0)
        positive("phase", "hysteresis_nm", 0.0, 5.0, inclusive_lo=True)
        if not self.phase.hysteresis_nm < self.phase.on_threshold_nm:
            bad("phase", "hysteresis_nm", f"less than on_threshold_nm ({self.phase.on_threshold_nm})")
        positive("phase", "min_push_s", 0.0, 1.0, inclusive_lo=True)
        positive("phase", "min_recovery_s", 0.0, 1.0, inclusive_lo=True)
        c = self.phase.cycles_for_period
        if isinstance(c, bool) or not isinstance(c, int) or not 1 <= c <= 20:
            bad("phase", "cycles_for_period", "an integer in 1..20")
        positive("phase", "min_confidence", 0.0, 1.0, inclusive_lo=True)
        positive("phase", "max_period_change", 0.0, 1.0)
        positive("phase", "stop_after_periods", 1.0, 10.0)
        positive("phase", "min_period_s", 0.1, 10.0)
        positive("phase", "max_period_s", 0.1, 10.0)
        if not self.phase.min_period_s < self.phase.max_period_s:
            bad("phase", "max_period_s", f"more than min_period_s ({self.phase.min_period_s})")
        if self.control.fusion not in FUSIONS:
            bad("control", "fusion", f"one of {list(FUSIONS)}")
        if self.control.voluntary not in ("phase_profile", "instant"):
            bad("control", "voluntary", "'phase_profile' or 'instant'")
        if self.control.force_correction not in ("aligned", "raw"):
            bad("control", "force_correction", "'aligned' or 'raw'")
        positive("control", "assist_gain", 0.0, 2.0, inclusive_lo=True)
        from alfs.model.parameters import MUSCLE_NAMES
        if any(m not in MUSCLE_NAMES for m in self.control.unstimulated):
            bad("control", "unstimulated", f"muscle names among {list(MUSCLE_NAMES)}")
        if self.emg.policy not in EMG_POLICIES:
            bad("emg", "policy", f"one of {list(EMG_POLICIES)}")
        if self.emg.enabled:
            if not self.emg.stream_name:
                bad("emg", "stream_name", "the LSL stream's name")
            if not self.emg.source_id:
                bad("emg", "source_id", "the LSL source_id of the amplifier (names alone are ambiguous on a "
                                        "network); `alfs session --list-streams` shows them")
        elif self.control.fusion == "assist_as_needed":
            bad("emg", "enabled", "true with fusion 'assist_as_needed' (it needs the voluntary activation); "
                                  "use fusion = \"full\" without EMG")
        positive("emg", "timeout_s", 0.0, 60.0)
        positive("emg", "rate_hz", 1020.0, 100000.0)      # above twice the 500 Hz band edge (paper 2.5)
        if isinstance(self.emg.channels, bool) or not 0 <= self.emg.channels <= 64:
            bad("emg", "channels", "0 (from the profile) or 1..64")
        positive("emg", "stale_ms", 20.0, 5000.0)
        positive("emg", "flat_window_s", 0.05, 10.0)
        positive("emg", "flat_threshold_uv", 0.0, 1000.0, inclusive_lo=True)
        positive("emg", "blanking_ms", 0.0, 20.0, inclusive_lo=True)
        positive("emg", "batch_ms", 0.0, 200.0, inclusive_lo=True)
        if self.emg.batch_ms >= self.emg.stale_ms / 2:
            bad("emg", "batch_ms", f"less than half of stale_ms ({self.emg.stale_ms})")
        if self.tables.objective not in ("forces", "activations"):
            bad("tables", "objective", "'forces' or 'activations'")
        if self.tables.force_bound not in ("hill", "paper"):
            bad("tables", "force_bound", "'hill' or 'paper'")
        from alfs.stim.governor import MAX_WATCHDOG_S
        positive("stimulation", "watchdog_ms", 10.0, MAX_WATCHDOG_S * 1e3)   # the governor's own limit

    # -- file ----------------------------------------------------------------------------------
    def to_dict(self) -> dict:
        """The settings as a TOML-able dict (what the recording stores)."""
        out = {"format": FORMAT, "version": VERSION}
        for name in _SECTIONS:
            out[name] = {k: (list(v) if isinstance(v, tuple) else v)
                         for k, v in dataclasses.asdict(getattr(self, name)).items()}
        return out

    def to_toml(self) -> str:
        """The settings as TOML text (no comments)."""
        lines = [f'format = "{FORMAT}"', f"version = {VERSION}"]
        for name in _SECTIONS:
            lines.append(f"\n[{name}]")
            for k, v in dataclasses.asdict(getattr(self, name)).items():
                lines.append(f"{k} = {_toml_value(v)}")
        return "\n".join(lines) + "\n"

    @classmethod
    def from_dict(cls, d: dict, source: str = "<session settings>", base_dir: str = ".") -> "SessionSettings":
        """Check a parsed session file (see `load`)."""
        if not isinstance(d, dict):
            raise ConfigError(f"{source}: not a session file (expected a TOML table)")
        if d.get("format") != FORMAT:
            raise ConfigError(f"{source}: not a session file: 'format' is {d.get('format')!r}, expected {FORMAT!r}")
        if d.get("version") != VERSION:
            raise ConfigError(f"{source}: session file version {d.get('version')!r}: this alfs reads version "
                              f"{VERSION} (docs/session.md, 'Versions')")
        unknown = sorted(set(d) - set(_SECTIONS) - {"format", "version"})
        if unknown:
            raise ConfigError(f"{source}: unknown section(s) {unknown}; expected {sorted(_SECTIONS)}")
        kw = {}
        for name, klass in _SECTIONS.items():
            raw = d.get(name, {})
            if not isinstance(raw, dict):
                raise ConfigError(f"{source}: [{name}] must be a table")
            known = {f.name: f for f in fields(klass)}
            extra = sorted(set(raw) - set(known))
            if extra:
                raise ConfigError(f"{source}: [{name}] unknown key(s) {extra}; expected some of {sorted(known)}")
            values = {}
            for key, value in raw.items():
                default = getattr(klass(), key)
                values[key] = _coerce(source, name, key, value, default)
            kw[name] = klass(**values)
        out = cls(**kw, source=source, base_dir=str(base_dir))
        out.check()
        return out

    @classmethod
    def load(cls, path) -> "SessionSettings":
        """Read and check a session file.

        Raises
        ------
        ConfigError
            Missing/unreadable file, not TOML, another format or version, an unknown key or a value out
            of range; the message names the file, section and key.
        """
        path = Path(path)
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise ConfigError(f"{path}: cannot read the session file: {exc}") from exc
        try:
            d = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"{path}: not valid TOML: {exc}") from exc
        return cls.from_dict(d, str(path), str(path.resolve().parent))


def _coerce(source, section, key, value, default):
    """Check a value's type against the default's (ints accepted for floats)."""
    where = f"{source}: [{section}] {key}"
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ConfigError(f"{where} = {value!r}: expected true or false")
        return value
    if isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where} = {value!r}: expected an integer")
        return value
    if isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where} = {value!r}: expected a number")
        return float(value)
    if isinstance(default, str):
        if not isinstance(value, str):
            raise ConfigError(f"{where} = {value!r}: expected a string")
        return value
    if isinstance(default, tuple):
        if not isinstance(value, (list, tuple)) or not all(isinstance(v, str) for v in value):
            raise ConfigError(f"{where} = {value!r}: expected a list of strings")
        return tuple(value)
    raise ConfigError(f"{where}: unsupported value {value!r}")


def _toml_value(v) -> str:
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    return '"' + str(v).replace("\\", "\\\\").replace('"', '\\"') + '"'
