"""A propulsion recording: EMG, pushrim force and joint angles, each with its rate, on one clock.

Sources of a full :class:`Recording` (the paper's pipeline, alfs.analysis.pipeline): a directory (or its
``recording.json`` manifest) of CSV files, and a C3D file read with ezc3d (:mod:`alfs.analysis.c3d`).

Sources of a :class:`KineticsRecording` (pushrim kinetics, maybe EMG, no joint angles: the push and cycle
analysis of alfs.analysis.kinetics): the project's own session recordings (``.h5``, read through
``alfs.recording.reader.open_recording``, docs/recording.md), Kinetics Toolkit files (``.ktk.zip``: a zip of
``data.json``, a ``ktk.TimeSeries`` with ``Forces`` and ``Moments`` of rows [x, y, z, 0] and labelled events) and
SmartWheel CSV exports (``.csv``: no header, 240 Hz, forces in columns 18-20 and moments in 21-23, 0-based, Mz
the moment about the axle, column 1 the sample index and 3 the wheel angle in degrees; the layout Kinetics
Toolkit's ``pushrimkinetics.read_file(..., 'smartwheel')`` reads). :func:`load_any` picks by file type.

The manifest (docs/signals.md, "Recording format")::

    {"format": "alfs-recording", "version": 1, "rim_radius_m": 0.265,
     "emg": {"file": "emg.csv", "rate_hz": 2000},
     "emg_reference": {"file": "emg_reference.csv", "rate_hz": 2000},   (optional)
     "force": {"file": "force.csv", "rate_hz": 80},
     "angles": {"file": "angles.csv", "rate_hz": 120},
     "provenance": "free text"}
"""
from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from alfs.analysis.channels import ANGLE_CHANNELS, ANGLE_CHANNELS_DEG, FORCE_CHANNELS, MUSCLES
from alfs.analysis.csvio import Stream, read_stream
from alfs.errors import ConfigError

log = logging.getLogger(__name__)

MANIFEST = "recording.json"
FORMAT = "alfs-recording"
VERSION = 1


@dataclass(frozen=True)
class Recording:
    """Everything the offline analysis needs.

    Attributes
    ----------
    source : str
        Where it came from (for messages).
    emg : Stream
        Channels: the muscles (subset of ``MUSCLES``, at least one), volts.
    force : Stream
        Channels ``FORCE_CHANNELS`` (N).
    angles : Stream
        Channels ``ANGLE_CHANNELS`` (rad).
    rim_radius_m : float
        Pushrim radius, m (moment about the axle = tangential force x radius).
    emg_reference : Stream or None
        Submaximal reference contraction of the same muscles, volts.
    meta : dict
    """

    source: str
    emg: Stream
    force: Stream
    angles: Stream
    rim_radius_m: float
    emg_reference: Stream | None = None
    meta: dict = field(default_factory=dict)

    @property
    def muscles(self) -> tuple:
        return self.emg.names


def check_channels(stream: Stream, allowed, required, what: str) -> None:
    """Refuse unknown and missing channel names, naming the file and the channel."""
    unknown = [n for n in stream.names if n not in allowed]
    if unknown:
        raise ConfigError(
            f"{what} file {stream.path}: unknown channel(s) {unknown}; expected names among {list(allowed)}"
        )
    missing = [n for n in required if n not in stream.names]
    if missing:
        raise ConfigError(f"{what} file {stream.path}: missing channel(s) {missing}")


def _angles_in_rad(stream: Stream) -> Stream:
    names = list(stream.names)
    data = stream.data.copy()
    for i, n in enumerate(names):
        if n in ANGLE_CHANNELS_DEG:
            names[i] = ANGLE_CHANNELS[ANGLE_CHANNELS_DEG.index(n)]
            data[:, i] = np.deg2rad(data[:, i])
    if len(set(names)) != len(names):
        raise ConfigError(f"angles file {stream.path}: a joint is given both in rad and in deg")
    order = [names.index(n) for n in ANGLE_CHANNELS]
    return Stream(stream.path, ANGLE_CHANNELS, data[:, order], stream.fs_hz, stream.t0_s)


def _reorder(stream: Stream, names) -> Stream:
    idx = [stream.names.index(n) for n in names]
    return Stream(stream.path, tuple(names), stream.data[:, idx], stream.fs_hz, stream.t0_s)


def validate(rec: Recording) -> Recording:
    """Check channel names, rim radius and EMG/reference agreement; return a canonical copy
    (force and angle columns in the standard order, angles in rad, reference in EMG order)."""
    check_channels(rec.emg, MUSCLES, (), "EMG")
    check_channels(rec.force, FORCE_CHANNELS, FORCE_CHANNELS, "force")
    check_channels(rec.angles, ANGLE_CHANNELS + ANGLE_CHANNELS_DEG, (), "angles")
    for joint, (rad, deg) in enumerate(zip(ANGLE_CHANNELS, ANGLE_CHANNELS_DEG)):
        if rad not in rec.angles.names and deg not in rec.angles.names:
            raise ConfigError(f"angles file {rec.angles.path}: missing channel {rad!r} (or {deg!r})")
    ref = rec.emg_reference
    if ref is not None:
        check_channels(ref, MUSCLES, rec.emg.names, "EMG reference")
        ref = _reorder(ref, rec.emg.names)
    r = rec.rim_radius_m
    if r is None or not isinstance(r, (int, float)) or not (0.1 <= float(r) <= 0.5):
        raise ConfigError(f"{rec.source}: rim_radius_m must be a pushrim radius in metres (0.1-0.5), got {r!r}")
    return Recording(rec.source, rec.emg, _reorder(rec.force, FORCE_CHANNELS), _angles_in_rad(rec.angles),
                     float(r), ref, dict(rec.meta))


def _section(manifest: dict, key: str, manifest_path: Path, required: bool = True):
    sec = manifest.get(key)
    if sec is None:
        if required:
            raise ConfigError(f"{manifest_path}: missing section {key!r} (expected {{\"file\": ..., \"rate_hz\": ...}})")
        return None
    if not isinstance(sec, dict) or "file" not in sec:
        raise ConfigError(f"{manifest_path}: section {key!r} must be an object with a 'file' field")
    rate = sec.get("rate_hz")
    if rate is not None and not isinstance(rate, (int, float)):
        raise ConfigError(f"{manifest_path}: {key}.rate_hz must be a number of Hz, got {rate!r}")
    role = {"emg": "EMG", "emg_reference": "EMG reference"}.get(key, key)
    return read_stream(manifest_path.parent / sec["file"], rate, role)


def load_csv_recording(path) -> Recording:
    """Load a recording directory (or its manifest file).

    Raises
    ------
    ConfigError
        Naming the manifest, file, field or channel at fault.
    """
    path = Path(path)
    manifest_path = path / MANIFEST if path.is_dir() else path
    if not manifest_path.is_file():
        raise ConfigError(f"{manifest_path}: recording manifest not found (see docs/signals.md, Recording format)")
    try:
        manifest = json.loads(manifest_path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ConfigError(f"{manifest_path}: not a readable JSON manifest ({exc})") from None
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
        raise ConfigError(f"{manifest_path}: 'format' must be {FORMAT!r}")
    if manifest.get("version") != VERSION:
        raise ConfigError(f"{manifest_path}: unsupported version {manifest.get('version')!r} (this alfs reads {VERSION})")
    if "rim_radius_m" not in manifest:
        raise ConfigError(f"{manifest_path}: missing field 'rim_radius_m' (pushrim radius, m)")
    rec = Recording(
        source=str(manifest_path),
        emg=_section(manifest, "emg", manifest_path),
        force=_section(manifest, "force", manifest_path),
        angles=_section(manifest, "angles", manifest_path),
        rim_radius_m=manifest["rim_radius_m"],
        emg_reference=_section(manifest, "emg_reference", manifest_path, required=False),
        meta={k: v for k, v in manifest.items() if k in ("provenance", "participant", "truth")},
    )
    return validate(rec)


def load_recording(path, rim_radius_m: float | None = None, emg_reference=None,
                   channel_map: dict | None = None) -> Recording:
    """Load a recording from a directory / manifest of CSV files, or from a ``.c3d`` file.

    Parameters
    ----------
    path : str or Path
    rim_radius_m : float, optional
        Overrides the manifest's value; required for C3D.
    emg_reference : Stream, optional
        Submaximal reference contraction; overrides the manifest's.
    channel_map : dict, optional
        C3D label renaming (C3D only).
    """
    p = Path(path)
    if p.suffix.lower() == ".c3d":
        from alfs.analysis.c3d import load_c3d_recording

        return load_c3d_recording(p, rim_radius_m, emg_reference, channel_map)
    if channel_map:
        raise ConfigError(f"{p}: a channel map only applies to C3D files")
    rec = load_csv_recording(p)
    if rim_radius_m is None and emg_reference is None:
        return rec
    return validate(Recording(rec.source, rec.emg, rec.force, rec.angles,
                              rec.rim_radius_m if rim_radius_m is None else rim_radius_m,
                              rec.emg_reference if emg_reference is None else emg_reference, rec.meta))


# --- pushrim kinetics recordings: the project's own (.h5), Kinetics Toolkit (.ktk.zip), SmartWheel (.csv) ---

#: SmartWheel CSV: sampling rate and 0-based columns (the export's fixed layout).
SMARTWHEEL_RATE_HZ = 240.0
SMARTWHEEL_COLUMNS = {"index": 1, "angle_deg": 3, "forces_n": (18, 19, 20), "moments_nm": (21, 22, 23)}
#: Rate onto which the irregular force samples of an ALFS recording are resampled (above both chips' 80-95 Hz).
ALFS_FORCE_RATE_HZ = 100.0


@dataclass(frozen=True)
class KineticsRecording:
    """Pushrim kinetics (and EMG if recorded), without joint angles.

    Attributes
    ----------
    source : str
    moment : Stream
        One channel ``moment_nm``: the propulsion moment about the axle, N·m, positive propulsive.
    forces : Stream or None
        ``tangential_n``, ``radial_n`` (ALFS) or ``fx_n``, ``fy_n``, ``fz_n`` (SmartWheel, its hub frame), N.
    rim_radius_m : float or None
    events : tuple of (float, str)
        Labelled events (time on the streams' clock, name), e.g. Kinetics Toolkit's push / recovery.
    emg : Stream or None
        Raw EMG, volts, channels named by muscle (session recordings).
    emg_mvc_v : dict or None
        MVC levels by muscle when the recording holds them (volts of envelope).
    kind : str
        ``alfs`` (own recording), ``ktk`` or ``smartwheel_csv``.
    meta : dict
    """

    source: str
    moment: Stream
    forces: Stream | None = None
    rim_radius_m: float | None = None
    events: tuple = ()
    emg: Stream | None = None
    emg_mvc_v: dict | None = None
    kind: str = ""
    meta: dict = field(default_factory=dict)


def _uniform(t_s, x, fs_hz, what):
    """Resample irregular samples (t_s increasing) onto a uniform grid by linear interpolation."""
    t = np.asarray(t_s, dtype=float)
    y = np.asarray(x, dtype=float)
    order = np.argsort(t, kind="stable")
    t, y = t[order], y[order]
    keep = np.concatenate([[True], np.diff(t) > 0])
    t, y = t[keep], y[keep]
    if t.size < 2:
        raise ConfigError(f"{what}: fewer than two samples")
    grid = np.arange(t[0], t[-1], 1.0 / fs_hz)
    cols = [np.interp(grid, t, y[:, j]) for j in range(y.shape[1])] if y.ndim == 2 else [np.interp(grid, t, y)]
    return grid, np.column_stack(cols)


def load_smartwheel_csv(path, rim_radius_m: float | None = None) -> KineticsRecording:
    """A SmartWheel CSV export (see the module docstring for the layout).

    Raises
    ------
    ConfigError
        Not readable, or too few columns / non-numeric cells, naming the file, row and column.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"SmartWheel file {p}: not a readable text file ({exc})") from None
    lines = [ln for ln in text.splitlines() if ln.strip()]
    if not lines:
        raise ConfigError(f"SmartWheel file {p}: empty")
    sep = ";" if lines[0].count(";") > lines[0].count(",") else ","
    need = max(SMARTWHEEL_COLUMNS["moments_nm"]) + 1
    rows = []
    for no, ln in enumerate(lines, start=1):
        cells = ln.split(sep)
        if len(cells) < need:
            raise ConfigError(f"SmartWheel file {p}, row {no}: {len(cells)} columns, a SmartWheel export has at "
                              f"least {need} (moments in columns 21-23, 0-based)")
        try:
            rows.append([float(cells[i]) for i in (SMARTWHEEL_COLUMNS["index"], *SMARTWHEEL_COLUMNS["forces_n"],
                                                     *SMARTWHEEL_COLUMNS["moments_nm"])])
        except ValueError:
            bad = next(i for i in range(need) if not _is_number(cells[i]))
            raise ConfigError(f"SmartWheel file {p}, row {no}, column {bad}: {cells[bad]!r} is not a number "
                              f"(a SmartWheel CSV has no header)") from None
    a = np.asarray(rows)
    n = a.shape[0]
    fs = SMARTWHEEL_RATE_HZ
    moment = Stream(str(p), ("moment_nm",), a[:, 6:7], fs)
    forces = Stream(str(p), ("fx_n", "fy_n", "fz_n"), a[:, 1:4], fs)
    return KineticsRecording(str(p), moment, forces, rim_radius_m, (), kind="smartwheel_csv",
                             meta={"samples": n, "rate_hz": fs})


def _is_number(s) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False


def _find_timeseries(obj):
    if isinstance(obj, dict):
        if obj.get("class__") == "ktk.TimeSeries":
            return obj
        for v in obj.values():
            found = _find_timeseries(v)
            if found is not None and "Moments" in found.get("data", {}):
                return found
    return None


def load_ktk_zip(path, rim_radius_m: float | None = None) -> KineticsRecording:
    """A Kinetics Toolkit ``.ktk.zip`` holding a TimeSeries with ``Moments`` (and ``Forces``) and events.

    Raises
    ------
    ConfigError
        Not a zip with data.json, no TimeSeries with Moments, a non-uniform time, naming the file and field.
    """
    import zipfile

    p = Path(path)
    try:
        with zipfile.ZipFile(p) as z:
            raw = z.read("data.json")
    except (OSError, zipfile.BadZipFile, KeyError) as exc:
        raise ConfigError(f"Kinetics Toolkit file {p}: not a ktk.zip with a data.json ({exc})") from None
    try:
        d = json.loads(raw)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ConfigError(f"Kinetics Toolkit file {p}: data.json is not JSON ({exc})") from None
    ts = _find_timeseries(d)
    if ts is None or "Moments" not in ts.get("data", {}):
        raise ConfigError(f"Kinetics Toolkit file {p}: no TimeSeries with a 'Moments' data key (pushrim kinetics)")
    try:
        t = np.asarray(ts["time"], dtype=float)
        moments = np.asarray(ts["data"]["Moments"], dtype=float)
        forces = np.asarray(ts["data"]["Forces"], dtype=float) if "Forces" in ts["data"] else None
    except (KeyError, TypeError, ValueError) as exc:
        raise ConfigError(f"Kinetics Toolkit file {p}: time / Moments / Forces not numeric arrays ({exc})") from None
    if moments.ndim != 2 or moments.shape[0] != t.size or moments.shape[1] < 3:
        raise ConfigError(f"Kinetics Toolkit file {p}: Moments of shape {moments.shape} for {t.size} times "
                          f"(expected rows [Mx, My, Mz, 0])")
    dt = np.diff(t)
    if t.size < 2 or np.any(dt <= 0) or np.max(np.abs(dt - np.median(dt))) > 1e-3 * np.median(dt):
        raise ConfigError(f"Kinetics Toolkit file {p}: time is not uniformly sampled")
    fs = 1.0 / np.median(dt)
    moment = Stream(str(p), ("moment_nm",), moments[:, 2:3], fs, float(t[0]))
    fstream = None
    if forces is not None and forces.shape[0] == t.size and forces.shape[1] >= 3:
        fstream = Stream(str(p), ("fx_n", "fy_n", "fz_n"), forces[:, :3], fs, float(t[0]))
    events = tuple((float(e["time"]), str(e["name"])) for e in ts.get("events", [])
                   if isinstance(e, dict) and "time" in e and "name" in e)
    return KineticsRecording(str(p), moment, fstream, rim_radius_m, events, kind="ktk",
                             meta={"rate_hz": fs, "samples": int(t.size)})


def load_session_recording(path, rim_radius_m: float | None = None) -> KineticsRecording:
    """The project's own recording (``alfs session``, ``alfs stream --record``) through open_recording.

    Forces: the ``forces/samples`` table when the session wrote it, else the raw counts of ``sensor/samples``
    through the recorded calibration record (the last re-tare offset applied), resampled at 100 Hz. The
    moment is the tangential force times the rim radius (``rim_radius_m``, else the session file's).

    Raises
    ------
    ConfigError
        Not a recording (RecordingFormatError), no forces and no calibration, no rim radius.
    """
    from alfs.recording.reader import open_recording

    p = Path(path)
    with open_recording(p) as rec:
        radius = rim_radius_m if rim_radius_m is not None else _radius_from_session_file(rec.session_file_text)
        f = rec.forces.samples
        if len(f):
            t = f.t_host_s
            x = np.column_stack([f.tangential_n, f.radial_n])
            what = f"{p}: forces/samples"
        else:
            t, x = _forces_from_counts(rec, p)
            what = f"{p}: sensor/samples through the calibration record"
        ok = np.isfinite(t) & np.all(np.isfinite(x), axis=1)
        grid, xu = _uniform(t[ok], x[ok], ALFS_FORCE_RATE_HZ, what)
        emg, mvc = _emg_of(rec, p)
        events = tuple((float(e.t_host_s), f"{e.kind}:{e.code}") for e in rec.log_events()
                       if e.kind in ("fault", "operator"))
        meta = {"software_version": rec.software_version, "closed_cleanly": rec.closed_cleanly,
                "firmware_identity": rec.firmware_identity, "start_host_s": rec.start_host_s,
                "session_settings": _json_attr(rec.attrs.get("session_settings", "")),
                "reference_cycle": str(rec.attrs.get("reference_cycle", ""))}
    if radius is None:
        raise ConfigError(f"{p}: no pushrim radius (give --rim-radius-m, in metres; the moment about the axle "
                          f"is the tangential force times it)")
    if not 0.1 <= float(radius) <= 0.5:
        raise ConfigError(f"{p}: rim radius must be a pushrim radius in metres (0.1-0.5), got {radius!r}")
    forces = Stream(what, FORCE_CHANNELS, xu, ALFS_FORCE_RATE_HZ, float(grid[0]))
    moment = Stream(what, ("moment_nm",), xu[:, :1] * float(radius), ALFS_FORCE_RATE_HZ, float(grid[0]))
    return KineticsRecording(str(p), moment, forces, float(radius), events, emg, mvc, kind="alfs", meta=meta)


def _json_attr(text: str):
    """A JSON attribute as a dict ({} when absent or not JSON)."""
    try:
        d = json.loads(text) if text else {}
    except ValueError:
        return {}
    return d if isinstance(d, dict) else {}


def _radius_from_session_file(text: str):
    if not text:
        return None
    try:
        import tomllib

        d = tomllib.loads(text)
    except Exception:  # noqa: BLE001 - a session file we cannot parse just gives no radius
        return None
    for where in (d, d.get("sensor", {}), d.get("wheelchair", {}), d.get("session", {})):
        if isinstance(where, dict) and isinstance(where.get("rim_radius_m"), (int, float)):
            return float(where["rim_radius_m"])
    return None


def _forces_from_counts(rec, p):
    from alfs.calibration.record import CalibrationRecord

    cal = rec.calibration_record
    if cal is None:
        raise ConfigError(f"{p}: raw counts only (recorded without a calibration): record with "
                          f"`alfs stream --calibration RECORD --record FILE`, or analyse a session recording")
    record = CalibrationRecord.from_dict(cal, f"{p} (calibration_record attribute)")
    for e in rec.log_events():
        if e.code == "calibration_offset":
            try:
                offset = json.loads(e.message).get("offset_counts")
            except ValueError:
                offset = None
            if offset:
                record = record.with_offset(np.asarray(offset, dtype=float))
    s = rec.sensor.samples
    good = ~((s.flags & 0x01).astype(bool)) if len(s) else np.zeros(0, dtype=bool)
    chip, t, v = s.chip[good], s.t_host_s[good], s.value[good].astype(float)
    if not (np.any(chip == 0) and np.any(chip == 1)):
        raise ConfigError(f"{p}: sensor/samples lacks one of the two chips: no forces")
    t_all = np.sort(np.concatenate([t[chip == 0], t[chip == 1]]))
    c0 = np.interp(t_all, t[chip == 0], v[chip == 0])
    c1 = np.interp(t_all, t[chip == 1], v[chip == 1])
    tn, rn = record.counts_to_force_n(c0, c1)
    return t_all, np.column_stack([np.asarray(tn, dtype=float), np.asarray(rn, dtype=float)])


def _emg_of(rec, p):
    e = rec.emg.samples
    if not len(e):
        return None, None
    t = e.t_host_s
    fs = (t.size - 1) / (t[-1] - t[0]) if t.size > 1 and t[-1] > t[0] else None
    if fs is None:
        return None, None
    names = tuple(rec.layout.emg_channels)
    emg = Stream(f"{p}: emg/samples", names, e.samples_v.astype(float), float(fs), float(t[0]))
    return emg, _session_mvc_v(rec, names) or _profile_mvc_v(rec.profile_text)


def _session_mvc_v(rec, names) -> dict | None:
    """The MVC levels the session normalised with at its end (session/mvc_levels: an MVC step at session
    start), volts by muscle; None when the session ran no MVC step."""
    t = rec.table("session/mvc_levels")
    if not len(t):
        return None
    last = np.asarray(t.column("mvc_v"))[-1]
    return {n: float(v) for n, v in zip(names, last) if np.isfinite(v) and v > 0}


def _profile_mvc_v(text: str) -> dict | None:
    """The recorded profile's MVC levels, volts by muscle. The session stores its profile as JSON with
    ``emg.channel[].mvc`` in ``emg.units``; a TOML profile with ``[emg.mvc_v]`` (volts) is read too."""
    if not text:
        return None
    try:
        prof = json.loads(text)
    except ValueError:
        try:
            import tomllib

            prof = tomllib.loads(text)
        except Exception:  # noqa: BLE001 - the profile's MVC levels are optional here
            return None
    emg = prof.get("emg") if isinstance(prof, dict) else None
    if not isinstance(emg, dict):
        return None
    if isinstance(emg.get("mvc_v"), dict):
        return {str(k): float(v) for k, v in emg["mvc_v"].items()}
    from alfs.emg.units import VOLT_UNITS        # the recorded samples are volts

    scale = VOLT_UNITS.get(str(emg.get("units", "")).strip().lower())
    levels = {str(c.get("muscle")): float(c["mvc"]) * scale for c in emg.get("channel") or []
              if isinstance(c, dict) and isinstance(c.get("mvc"), (int, float))} if scale else {}
    return levels or None


def load_any(path, rim_radius_m: float | None = None, emg_reference=None, channel_map: dict | None = None):
    """Load any recording ``alfs analyze`` reads, by file type.

    ``.h5``/``.hdf5``: the project's session recording; ``.ktk.zip``/``.zip``: Kinetics Toolkit; ``.csv``: a
    SmartWheel export (the CSV format of docs/signals.md is a directory with recording.json); ``.c3d`` and
    directories / manifests: :func:`load_recording`.

    Returns
    -------
    Recording or KineticsRecording
    """
    p = Path(path)
    suffix = p.suffix.lower()
    if p.is_file() and suffix in (".h5", ".hdf5", ".zip", ".csv"):
        if channel_map or emg_reference is not None:
            raise ConfigError(f"{p}: --channel-map and --emg-reference apply to CSV directories and C3D files")
        if suffix in (".h5", ".hdf5"):
            return load_session_recording(p, rim_radius_m)
        if suffix == ".zip":
            return load_ktk_zip(p, rim_radius_m)
        return load_smartwheel_csv(p, rim_radius_m)
    return load_recording(p, rim_radius_m, emg_reference, channel_map)
