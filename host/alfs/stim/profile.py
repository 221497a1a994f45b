"""The person profile: who is stimulated, on which channels, between which limits (versioned TOML).

The file format is documented field by field in docs/stimulation.md; `profiles/` holds examples. A
profile is validated as a whole when it is read (`load_profile`) and again against the stimulator it
is used with (`Profile.check_device`): every refusal names the file, the field and the limit, and a
value that does not apply to the chosen modulation, or a field this version does not know, is refused
rather than ignored (a misspelt optional ceiling must never be silently dropped).

Versions: ``version`` counts the revisions of one person's profile. `save_new_version` writes the
next version to the same path and keeps the previous file beside it as ``<stem>.v<N>.toml``, with a
``[[history]]`` entry saying what changed. The writer does not keep TOML comments: notes go in the
``notes`` / ``electrode`` fields.
"""
from __future__ import annotations

import math
import os
import tomllib
from dataclasses import dataclass, field, replace
from datetime import datetime, timezone
from pathlib import Path
from typing import TYPE_CHECKING, Any

from alfs.errors import ConfigError
from alfs.model.parameters import MUSCLE_NAMES

if TYPE_CHECKING:  # pragma: no cover
    from alfs.stim.stimulator import DeviceLimits

PROFILE_FORMAT = "alfs-stim-profile"
FORMAT_VERSIONS = (1,)
MODULATIONS = ("current", "pulse_width")
MAX_CHANNELS = 8
"""Channels 1-8 (the contract between the helpers; RehaStim2 has 8)."""
MAX_EMG_CHANNELS = 64
DEFAULT_DEAD_BAND = 0.02
"""Activations below this give zero stimulation (design value, see docs/stimulation.md)."""
MAX_DEAD_BAND = 0.2
MAX_RAMP_S = 30.0
MAX_SLEW_MA_PER_S = 1000.0
"""Highest slew limit of the current a profile may set (design value, no literature number: issue 9 asks for
a slew limit without giving one). At 1000 mA/s a channel rises at most 12.5 mA per 80 Hz control tick and
25 mA per pulse at 40 Hz, so a step from zero to a typical 40-50 mA cap still spans two or more pulses
(the governor's smoothing of a jerk); above it a typo (2500 for 250) would turn the limit off in effect."""
MAX_SLEW_US_PER_S = 8000.0
"""The same for the pulse width (design value): 200 µs per pulse at 40 Hz, so a step from zero to a
typical 300-400 µs cap spans two or more pulses."""

_CURRENT_FIELDS = ("threshold_ma", "max_comfortable_ma", "pulse_width_us")
_PULSE_WIDTH_FIELDS = ("current_ma", "threshold_us", "max_comfortable_us")


@dataclass(frozen=True)
class ChannelProfile:
    """One stimulation channel of one person.

    With ``modulation = "current"`` the pulse width is fixed (``pulse_width_us``) and the current is
    modulated between ``threshold_ma`` (motor threshold) and ``max_comfortable_ma``; with
    ``"pulse_width"`` the current is fixed (``current_ma``) and the pulse width is modulated between
    ``threshold_us`` and ``max_comfortable_us``. ``max_charge_uc`` (optional) caps the charge of one
    pulse phase, current x width (1 mA x 1 µs = 1 nC).
    """

    channel: int
    muscle: str
    threshold_ma: float | None = None
    max_comfortable_ma: float | None = None
    pulse_width_us: float | None = None
    current_ma: float | None = None
    threshold_us: float | None = None
    max_comfortable_us: float | None = None
    max_charge_uc: float | None = None
    electrode: str = ""
    notes: str = ""

    def range_(self, modulation: str) -> tuple[float, float]:
        """(threshold, max comfortable) of the modulated quantity: mA for current, µs for pulse width."""
        if modulation == "current":
            return float(self.threshold_ma), float(self.max_comfortable_ma)
        return float(self.threshold_us), float(self.max_comfortable_us)

    def fixed(self, modulation: str) -> float:
        """The quantity held fixed: the pulse width (µs) for current modulation, the current (mA) otherwise."""
        return float(self.pulse_width_us) if modulation == "current" else float(self.current_ma)

    def charge_uc(self, modulation: str, value: float) -> float:
        """Charge of one pulse phase (µC) when the modulated quantity is `value`."""
        return value * self.fixed(modulation) / 1000.0

    def charge_cap(self, modulation: str) -> float | None:
        """The largest modulated value the charge ceiling allows (mA or µs), None without a ceiling."""
        if self.max_charge_uc is None:
            return None
        return self.max_charge_uc * 1000.0 / self.fixed(modulation)


@dataclass(frozen=True)
class EmgChannel:
    """One EMG amplifier channel (1-based) and the muscle it records; ``mvc`` its envelope at MVC."""

    channel: int
    muscle: str
    mvc: float | None = None


@dataclass(frozen=True)
class EmgMap:
    """EMG side of the profile: amplifier channel -> muscle, optional MVC levels (in ``units``)."""

    channels: tuple[EmgChannel, ...] = ()
    units: str | None = None

    def channel_of(self, muscle: str) -> int | None:
        for c in self.channels:
            if c.muscle == muscle:
                return c.channel
        return None

    def mvc(self) -> dict[str, float]:
        """MVC level per muscle, for the muscles that have one."""
        return {c.muscle: c.mvc for c in self.channels if c.mvc is not None}


@dataclass(frozen=True)
class HistoryEntry:
    version: int
    utc: str
    change: str


@dataclass(frozen=True)
class Profile:
    """A validated person profile (see the module docstring and docs/stimulation.md)."""

    person: str
    version: int
    frequency_hz: float
    ramp_s: float
    slew_ma_per_s: float | None
    modulation: str
    channels: tuple[ChannelProfile, ...]
    slew_us_per_s: float | None = None
    dead_band: float = DEFAULT_DEAD_BAND
    simulated: bool = False
    notes: str = ""
    emg: EmgMap = field(default_factory=EmgMap)
    history: tuple[HistoryEntry, ...] = ()
    source: str = "<memory>"

    # -- queries -----------------------------------------------------------------------------------
    @property
    def channel_numbers(self) -> tuple[int, ...]:
        return tuple(c.channel for c in self.channels)

    def channel(self, number: int) -> ChannelProfile:
        for c in self.channels:
            if c.channel == number:
                return c
        raise ConfigError(f"{self.source}: no channel {number} in the profile (channels {self.channel_numbers})")

    def channel_for_muscle(self, muscle: str) -> ChannelProfile | None:
        for c in self.channels:
            if c.muscle == muscle:
                return c
        return None

    @property
    def slew_per_s(self) -> float:
        """Slew limit of the modulated quantity: mA/s (current) or µs/s (pulse width)."""
        return float(self.slew_ma_per_s if self.modulation == "current" else self.slew_us_per_s)

    @property
    def unit(self) -> str:
        return "mA" if self.modulation == "current" else "us"

    # -- checks --------------------------------------------------------------------------------------
    def check_device(self, limits: "DeviceLimits") -> None:
        """Refuse (ConfigError naming file, field and limit) a profile the device cannot honour."""
        src, dev = self.source, limits.name
        lo_f, hi_f = limits.frequency_hz
        if not lo_f <= self.frequency_hz <= hi_f:
            raise ConfigError(f"{src}: field 'stimulation.frequency_hz' = {self.frequency_hz:g} Hz is outside "
                              f"the {dev} range {lo_f:g}-{hi_f:g} Hz")
        i_hi = limits.current_ma[1]
        w_lo, w_hi = limits.pulse_width_us
        for i, c in enumerate(self.channels):
            where = f"{src}: channel {c.channel} (entry {i + 1})"
            if not 1 <= c.channel <= limits.n_channels:
                raise ConfigError(f"{where}: field 'channel' = {c.channel}: the {dev} has channels "
                                  f"1-{limits.n_channels}")
            currents = (("max_comfortable_ma", c.max_comfortable_ma), ("threshold_ma", c.threshold_ma),
                        ("current_ma", c.current_ma))
            for name, v in currents:
                if v is not None and v > i_hi:
                    raise ConfigError(f"{where}: field {name!r} = {v:g} mA is above the {dev} limit of "
                                      f"{i_hi:g} mA")
            widths = (("pulse_width_us", c.pulse_width_us), ("threshold_us", c.threshold_us),
                      ("max_comfortable_us", c.max_comfortable_us))
            for name, v in widths:
                if v is not None and not w_lo <= v <= w_hi:
                    raise ConfigError(f"{where}: field {name!r} = {v:g} us is outside the {dev} range "
                                      f"{w_lo:g}-{w_hi:g} us")

    # -- conversion ----------------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"format": PROFILE_FORMAT, "format_version": FORMAT_VERSIONS[-1],
                             "person": self.person, "version": self.version, "simulated": self.simulated}
        if self.notes:
            d["notes"] = self.notes
        stim: dict[str, Any] = {"frequency_hz": self.frequency_hz, "ramp_s": self.ramp_s,
                                "modulation": self.modulation, "dead_band": self.dead_band}
        if self.slew_ma_per_s is not None:
            stim["slew_ma_per_s"] = self.slew_ma_per_s
        if self.slew_us_per_s is not None:
            stim["slew_us_per_s"] = self.slew_us_per_s
        d["stimulation"] = stim
        chans = []
        for c in self.channels:
            e: dict[str, Any] = {"channel": c.channel, "muscle": c.muscle}
            for name in (*_CURRENT_FIELDS, *_PULSE_WIDTH_FIELDS, "max_charge_uc"):
                v = getattr(c, name)
                if v is not None:
                    e[name] = v
            if c.electrode:
                e["electrode"] = c.electrode
            if c.notes:
                e["notes"] = c.notes
            chans.append(e)
        d["channel"] = chans
        if self.emg.channels:
            emg: dict[str, Any] = {}
            if self.emg.units is not None:
                emg["units"] = self.emg.units
            emg["channel"] = [{"channel": e.channel, "muscle": e.muscle, **({"mvc": e.mvc} if e.mvc is not None
                                                                            else {})}
                              for e in self.emg.channels]
            d["emg"] = emg
        if self.history:
            d["history"] = [{"version": h.version, "utc": h.utc, "change": h.change} for h in self.history]
        return d

    def with_channel(self, number: int, **changes) -> "Profile":
        """A copy with channel `number`'s fields changed (validated again as a whole)."""
        chans = tuple(replace(c, **changes) if c.channel == number else c for c in self.channels)
        if chans == self.channels and number not in self.channel_numbers:
            raise ConfigError(f"{self.source}: no channel {number} in the profile")
        return parse_profile(replace(self, channels=chans).to_dict(), self.source)


# -- parsing -----------------------------------------------------------------------------------------
class _Reader:
    """Field access with messages that name the file and the field."""

    def __init__(self, source: str, table: dict, prefix: str, where: str = ""):
        self.source, self.table, self.prefix, self.where = source, table, prefix, where
        self.used: set[str] = set()

    def _name(self, key: str) -> str:
        return f"{self.prefix}{key}"

    def fail(self, key: str, what: str) -> ConfigError:
        return ConfigError(f"{self.source}: {self.where}field {self._name(key)!r}: {what}")

    def has(self, key: str) -> bool:
        return key in self.table

    def number(self, key: str, unit: str, *, required: bool = True, gt: float | None = None,
               ge: float | None = None, le: float | None = None, lt: float | None = None) -> float | None:
        self.used.add(key)
        if key not in self.table:
            if required:
                raise self.fail(key, f"missing (expected a number of {unit})")
            return None
        v = self.table[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise self.fail(key, f"expected a number of {unit}, got {v!r}")
        v = float(v)
        if not math.isfinite(v):
            raise self.fail(key, f"expected a finite number of {unit}, got {v!r}")
        bounds = []
        if gt is not None and not v > gt:
            bounds.append(f"> {gt:g}")
        if ge is not None and not v >= ge:
            bounds.append(f">= {ge:g}")
        if le is not None and not v <= le:
            bounds.append(f"<= {le:g}")
        if lt is not None and not v < lt:
            bounds.append(f"< {lt:g}")
        if bounds:
            raise self.fail(key, f"expected {' and '.join(bounds)} {unit}, got {v:g}")
        return v

    def integer(self, key: str, lo: int, hi: int, what: str) -> int:
        self.used.add(key)
        if key not in self.table:
            raise self.fail(key, f"missing (expected {what}, an integer {lo}-{hi})")
        v = self.table[key]
        if isinstance(v, bool) or not isinstance(v, int):
            raise self.fail(key, f"expected {what}, an integer {lo}-{hi}, got {v!r}")
        if not lo <= v <= hi:
            raise self.fail(key, f"expected {what}, an integer {lo}-{hi}, got {v}")
        return v

    def string(self, key: str, *, required: bool = False, choices: tuple[str, ...] | None = None,
               default: str = "") -> str:
        self.used.add(key)
        if key not in self.table:
            if required:
                raise self.fail(key, "missing (expected " + (f"one of {list(choices)}" if choices else "a text")
                                + ")")
            return default
        v = self.table[key]
        if not isinstance(v, str):
            raise self.fail(key, f"expected a text, got {v!r}")
        if choices is not None and v not in choices:
            raise self.fail(key, f"expected one of {list(choices)}, got {v!r}")
        if required and not v.strip():
            raise self.fail(key, "expected a non-empty text")
        return v

    def boolean(self, key: str, default: bool) -> bool:
        self.used.add(key)
        v = self.table.get(key, default)
        if not isinstance(v, bool):
            raise self.fail(key, f"expected true or false, got {v!r}")
        return v

    def muscle(self, key: str = "muscle") -> str:
        m = self.string(key, required=True)
        if m not in MUSCLE_NAMES:
            raise self.fail(key, f"unknown muscle {m!r}, expected one of {list(MUSCLE_NAMES)}")
        return m

    def refuse_unknown(self, known: tuple[str, ...]) -> None:
        extra = sorted(set(self.table) - set(known))
        if extra:
            raise ConfigError(f"{self.source}: {self.where}unknown field(s) {[self._name(k) for k in extra]} "
                              f"(known here: {list(known)}); a misspelt field would otherwise be ignored")


def _table(source: str, d: dict, key: str, required: bool) -> dict:
    if key not in d:
        if required:
            raise ConfigError(f"{source}: table [{key}] is missing")
        return {}
    v = d[key]
    if not isinstance(v, dict):
        raise ConfigError(f"{source}: field {key!r}: expected a table [{key}], got {type(v).__name__}")
    return v


def _array_of_tables(source: str, d: dict, key: str, required: bool, label: str) -> list[dict]:
    if key not in d:
        if required:
            raise ConfigError(f"{source}: no [[{label}]] entries (expected at least one)")
        return []
    v = d[key]
    if not isinstance(v, list) or not all(isinstance(x, dict) for x in v):
        raise ConfigError(f"{source}: field {label!r}: expected [[{label}]] tables")
    if required and not v:
        raise ConfigError(f"{source}: no [[{label}]] entries (expected at least one)")
    return v


def _parse_channel(source: str, i: int, t: dict, modulation: str) -> ChannelProfile:
    r = _Reader(source, t, "", f"[[channel]] entry {i + 1}: ")
    number = r.integer("channel", 1, MAX_CHANNELS, "the stimulator channel")
    r.where = f"channel {number} (entry {i + 1}): "
    muscle = r.muscle()
    values: dict[str, float | None] = {}
    own, other = ((_CURRENT_FIELDS, _PULSE_WIDTH_FIELDS) if modulation == "current"
                  else (_PULSE_WIDTH_FIELDS, _CURRENT_FIELDS))
    for name in other:
        if r.has(name):
            raise r.fail(name, f"does not apply with modulation = {modulation!r} (this modulation uses "
                               f"{list(own)})")
    if modulation == "current":
        values["threshold_ma"] = r.number("threshold_ma", "mA", gt=0)
        values["max_comfortable_ma"] = r.number("max_comfortable_ma", "mA", gt=0)
        values["pulse_width_us"] = r.number("pulse_width_us", "us", gt=0)
        lo_key, hi_key = "threshold_ma", "max_comfortable_ma"
    else:
        values["current_ma"] = r.number("current_ma", "mA", gt=0)
        values["threshold_us"] = r.number("threshold_us", "us", gt=0)
        values["max_comfortable_us"] = r.number("max_comfortable_us", "us", gt=0)
        lo_key, hi_key = "threshold_us", "max_comfortable_us"
    if not values[lo_key] < values[hi_key]:
        raise r.fail(lo_key, f"the motor threshold ({values[lo_key]:g}) must be below {hi_key} "
                             f"({values[hi_key]:g})")
    charge = r.number("max_charge_uc", "uC", required=False, gt=0)
    c = ChannelProfile(channel=number, muscle=muscle, max_charge_uc=charge,
                       electrode=r.string("electrode"), notes=r.string("notes"), **values)
    if charge is not None:
        lo, _ = c.range_(modulation)
        q_lo = c.charge_uc(modulation, lo)
        if q_lo > charge:
            raise r.fail("max_charge_uc", f"{charge:g} uC is below the charge at the motor threshold "
                                          f"({q_lo:g} uC): the channel could never reach its threshold")
    r.refuse_unknown(("channel", "muscle", "electrode", "notes", "max_charge_uc", *own))
    return c


def _parse_emg(source: str, d: dict) -> EmgMap:
    t = _table(source, d, "emg", required=False)
    if not t:
        return EmgMap()
    r = _Reader(source, t, "emg.")
    units = r.string("units", default="") or None
    entries = _array_of_tables(source, t, "channel", required=True, label="emg.channel")
    r.used.add("channel")
    r.refuse_unknown(("units", "channel"))
    out: list[EmgChannel] = []
    seen_ch: dict[int, int] = {}
    seen_m: dict[str, int] = {}
    for i, e in enumerate(entries):
        er = _Reader(source, e, "", f"[[emg.channel]] entry {i + 1}: ")
        ch = er.integer("channel", 1, MAX_EMG_CHANNELS, "the amplifier channel")
        m = er.muscle()
        mvc = er.number("mvc", units or "envelope units", required=False, gt=0)
        er.refuse_unknown(("channel", "muscle", "mvc"))
        if ch in seen_ch:
            raise ConfigError(f"{source}: EMG channel {ch} appears twice (entries {seen_ch[ch] + 1} and {i + 1})")
        if m in seen_m:
            raise ConfigError(f"{source}: muscle {m!r} is recorded by two EMG channels (entries "
                              f"{seen_m[m] + 1} and {i + 1}); one channel per muscle")
        seen_ch[ch], seen_m[m] = i, i
        out.append(EmgChannel(ch, m, mvc))
    if any(c.mvc is not None for c in out) and units is None:
        raise ConfigError(f"{source}: field 'emg.units': missing (MVC levels are given, say in which units, "
                          f"e.g. \"mV\")")
    return EmgMap(tuple(sorted(out, key=lambda c: c.channel)), units)


def parse_profile(d: dict, source: str = "<profile>") -> Profile:
    """Validate a profile given as the dict TOML gives; ConfigError naming `source` and the field."""
    if not isinstance(d, dict):
        raise ConfigError(f"{source}: not a stimulation profile (expected a TOML table)")
    if d.get("format") != PROFILE_FORMAT:
        raise ConfigError(f"{source}: not a stimulation profile: field 'format' is {d.get('format')!r}, "
                          f"expected {PROFILE_FORMAT!r}")
    r = _Reader(source, d, "")
    fv = d.get("format_version")
    if isinstance(fv, bool) or fv not in FORMAT_VERSIONS:
        raise ConfigError(f"{source}: field 'format_version' = {fv!r}: this alfs reads profile format "
                          f"version(s) {list(FORMAT_VERSIONS)}")
    r.used.update(("format", "format_version"))
    person = r.string("person", required=True)
    version = r.integer("version", 1, 10 ** 6, "the profile's revision number")
    simulated = r.boolean("simulated", False)
    notes = r.string("notes")
    stim_t = _table(source, d, "stimulation", required=True)
    s = _Reader(source, stim_t, "stimulation.")
    modulation = s.string("modulation", required=True, choices=MODULATIONS)
    frequency_hz = s.number("frequency_hz", "Hz", gt=0)
    ramp_s = s.number("ramp_s", "s", ge=0, le=MAX_RAMP_S)
    dead_band = s.number("dead_band", "(activation, 0-1)", required=False, ge=0, lt=MAX_DEAD_BAND)
    slew_ma = s.number("slew_ma_per_s", "mA/s", required=modulation == "current", gt=0, le=MAX_SLEW_MA_PER_S)
    slew_us = s.number("slew_us_per_s", "us/s", required=modulation == "pulse_width", gt=0, le=MAX_SLEW_US_PER_S)
    s.refuse_unknown(("modulation", "frequency_hz", "ramp_s", "dead_band", "slew_ma_per_s", "slew_us_per_s"))
    entries = _array_of_tables(source, d, "channel", required=True, label="channel")
    chans: list[ChannelProfile] = []
    for i, e in enumerate(entries):
        c = _parse_channel(source, i, e, modulation)
        for j, prev in enumerate(chans):
            if prev.channel == c.channel:
                raise ConfigError(f"{source}: duplicate channel {c.channel} (entries {j + 1} and {i + 1})")
            if prev.muscle == c.muscle:
                raise ConfigError(f"{source}: muscle {c.muscle!r} is on channels {prev.channel} and {c.channel}: "
                                  f"one channel per muscle")
        chans.append(c)
    emg = _parse_emg(source, d)
    history = []
    for i, h in enumerate(_array_of_tables(source, d, "history", required=False, label="history")):
        hr = _Reader(source, h, "", f"[[history]] entry {i + 1}: ")
        history.append(HistoryEntry(hr.integer("version", 1, 10 ** 6, "a profile version"),
                                    hr.string("utc", required=True), hr.string("change", required=True)))
        hr.refuse_unknown(("version", "utc", "change"))
    r.used.update(("stimulation", "channel", "emg", "history"))
    r.refuse_unknown(("format", "format_version", "person", "version", "simulated", "notes", "stimulation",
                      "channel", "emg", "history"))
    return Profile(person=person, version=version, frequency_hz=frequency_hz, ramp_s=ramp_s,
                   slew_ma_per_s=slew_ma, slew_us_per_s=slew_us, modulation=modulation,
                   dead_band=DEFAULT_DEAD_BAND if dead_band is None else dead_band,
                   channels=tuple(sorted(chans, key=lambda c: c.channel)), simulated=simulated, notes=notes,
                   emg=emg, history=tuple(history), source=source)


def load_profile(path, limits: "DeviceLimits | None" = None) -> Profile:
    """Read and validate a profile file; with `limits`, also check it against that device."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read the stimulation profile: {exc.strerror or exc}") from exc
    try:
        d = tomllib.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(f"{path}: the stimulation profile is not valid TOML: {exc}") from exc
    profile = parse_profile(d, str(path))
    if limits is not None:
        profile.check_device(limits)
    return profile


def dumps_profile(profile: Profile) -> str:
    import tomli_w
    head = ("# ALFS-FES stimulation profile (format: docs/stimulation.md). Written by alfs; comments are not "
            "kept,\n# write notes in the 'notes' and 'electrode' fields.\n")
    return head + tomli_w.dumps(profile.to_dict())


@dataclass(frozen=True)
class SavedProfile:
    profile: Profile
    path: Path
    archived: Path | None


def _utc_now() -> str:
    return datetime.now(timezone.utc).replace(microsecond=0).isoformat().replace("+00:00", "Z")


def _write_atomic(path: Path, text: str, *, exclusive: bool = False) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with open(tmp, "w", encoding="utf-8") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    if exclusive:
        try:
            os.link(tmp, path)  # fails if `path` exists: never overwrite an archived version
        finally:
            os.unlink(tmp)
    else:
        os.replace(tmp, path)


def save_new_version(profile: Profile, path, change: str, *, utc: str | None = None) -> SavedProfile:
    """Write `profile` as the next version at `path`, keeping the file there as ``<stem>.v<N>.toml``.

    Refuses (ConfigError) when the file on disk is not the version `profile` was loaded as (someone
    saved in between), and never overwrites an archived version.
    """
    path = Path(path)
    if not change.strip():
        raise ConfigError("a new profile version needs a description of the change")
    archived = None
    new_version = profile.version + 1
    if path.exists():
        on_disk = load_profile(path)
        if on_disk.version != profile.version:
            raise ConfigError(f"{path}: the file on disk is version {on_disk.version}, these changes were made to "
                              f"version {profile.version}: reload the profile and redo them")
        archived = path.with_name(f"{path.stem}.v{on_disk.version}{path.suffix}")
        if archived.exists():
            if archived.read_bytes() != path.read_bytes():
                raise ConfigError(f"{archived}: an archived version {on_disk.version} already exists and differs "
                                  f"from {path}; not overwriting either")
        else:
            _write_atomic(archived, path.read_text(encoding="utf-8"), exclusive=True)
    entry = HistoryEntry(new_version, utc or _utc_now(), change.strip())
    new = replace(profile, version=new_version, history=(*profile.history, entry), source=str(path))
    new = parse_profile(new.to_dict(), str(path))  # the written file must be one we would read back
    _write_atomic(path, dumps_profile(new))
    return SavedProfile(new, path, archived)
