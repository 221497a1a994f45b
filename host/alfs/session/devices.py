"""Open the real devices a session file names, run the startup checks, and close everything on the way out.

`open_session_devices` is a context manager: whatever fails at start (sensor not found, calibration of
another board, no EMG stream, stimulator silent, profile missing a muscle) closes what was already open and
raises the typed error with its message; on exit the session is stopped (zero first, recording closed).
"""
from __future__ import annotations

import contextlib
import logging
import os

from alfs.errors import ConfigError

log = logging.getLogger(__name__)


def emg_channel_count(settings, profile) -> int:
    if settings.emg.channels:
        return int(settings.emg.channels)
    chans = [c.channel for c in profile.emg.channels]
    if not chans:
        raise ConfigError(f"profile {profile.source}: no [[emg.channel]]: set [emg] channels in the session file "
                          f"or map the amplifier's channels to muscles in the profile")
    return max(chans)


def _port_of_spec(spec: str) -> str:
    """The serial port a stimulator spec names ('' for sim and the virtual CAN bus)."""
    kind, _, rest = spec.partition(":")
    if kind == "rehastim2":
        return rest
    if kind == "canopen" and rest.startswith("slcan:"):
        return rest[len("slcan:"):].split(":node=")[0].split(":")[0]
    return ""


def effective_settings(settings, port=None, stimulator=None, no_stimulation=False):
    """The settings the session really runs with: the command line's --port / --stimulator applied (and no
    stimulator with --no-stimulation), so that the recording (attribute ``session_settings``, ``stimulator``)
    and every message name the devices actually used. Returns (settings, {option: value} of the overrides)."""
    overrides = {}
    changes = {}
    if port and port != settings.sensor.port:
        overrides["--port"] = port
        changes[("sensor", "port")] = port
    if no_stimulation:
        if settings.stimulation.stimulator:
            overrides["--no-stimulation"] = True
            changes[("stimulation", "stimulator")] = ""
    elif stimulator and stimulator != settings.stimulation.stimulator:
        overrides["--stimulator"] = stimulator
        changes[("stimulation", "stimulator")] = stimulator
    return (settings.changed(changes) if changes else settings), overrides


def load_calibration(settings, record_cls):
    """The session file's calibration record; a file that is not one (a profile, a session file, any text
    that is not JSON) is refused as "not a calibration record", naming the key, not as a corrupt record."""
    path = settings.path(settings.sensor.calibration)
    try:
        return record_cls.load(path)
    except ConfigError as exc:
        if "not valid JSON" not in str(exc):
            raise
        what = "not JSON"
        try:
            import tomllib
            with open(path, "rb") as fh:
                fmt = tomllib.load(fh).get("format", "")
            what = {"alfs-stim-profile": "a stimulation profile", "alfs-session": "a session file"}.get(
                fmt, f"a TOML file (format {fmt!r})" if fmt else "a TOML file")
        except (OSError, ValueError):
            pass
        raise ConfigError(f"{settings.source}: [sensor] calibration = {settings.sensor.calibration!r}: {path} is "
                          f"not a calibration record ({what}); expected the JSON record `alfs calibrate` wrote "
                          f"for this sensor (calibration/records/*.json)") from None


@contextlib.contextmanager
def open_session_devices(settings, *, port=None, stimulator=None, no_stimulation=False, record_path,
                         out=print, fault_plan=None, stream=None, session_text="", progress=True, lsl_out=False,
                         allow_simulated_profile=None):
    """Yield a started LiveSession on the devices the settings name (module docstring).

    `port`, `stimulator` and `no_stimulation` override the session file (`effective_settings`: the recording
    holds what was used); `allow_simulated_profile` is the operator's reason to drive a stimulator that may be
    real with a profile marked simulated (the governor refuses it otherwise)."""
    from alfs.calibration.record import CalibrationRecord
    from alfs.link import SensorLink
    from alfs.session.control import load_control
    from alfs.session.demo import _load_control_with_progress
    from alfs.session.faults import NO_FAULTS, FaultInjector
    from alfs.session.runner import LiveSession
    from alfs.stim.profile import load_profile
    from alfs.stim.stimulator import from_spec

    settings, overrides = effective_settings(settings, port, stimulator, no_stimulation)
    port = settings.sensor.port
    if not port:
        raise ConfigError(f"{settings.source}: no sensor port: set [sensor] port or pass --port")
    if not settings.stimulation.profile:
        raise ConfigError(f"{settings.source}: [stimulation] profile is required (the person's profile: "
                          f"channels, limits and the EMG channel map)")
    profile = load_profile(settings.path(settings.stimulation.profile))
    if not settings.sensor.calibration:
        raise ConfigError(f"{settings.source}: [sensor] calibration is required (the session works in newtons, "
                          f"with or without stimulation); to record raw counts only, use `alfs stream --record`")
    record = load_calibration(settings, CalibrationRecord)
    spec = settings.stimulation.stimulator
    if not no_stimulation and not spec:
        raise ConfigError(f"{settings.source}: no stimulator: set [stimulation] stimulator, pass --stimulator "
                          f"SPEC, or record only with --no-stimulation")
    stim_port = _port_of_spec(spec) if not no_stimulation else ""
    if stim_port and os.path.realpath(stim_port) == os.path.realpath(port):
        where = "--stimulator" if "--stimulator" in overrides else f"{settings.source}: [stimulation] stimulator"
        raise ConfigError(f"{where} {spec!r} names the sensor's own port ({port}): give the stimulator's port "
                          f"(the sensor's is [sensor] port / --port)")
    injector = FaultInjector.load(fault_plan) if fault_plan else NO_FAULTS
    import sys
    control = _load_control_with_progress(settings, stream or sys.stdout, progress, load_control)
    stack = contextlib.ExitStack()
    session = None
    try:
        link = SensorLink(port)
        link.open()
        stack.callback(link.close)
        emg = None
        if settings.emg.enabled:
            from alfs.emg.lsl_source import EmgStreamSpec, LslEmgSource
            n = emg_channel_count(settings, profile)
            names = {c.channel: c.muscle for c in profile.emg.channels}
            emg = LslEmgSource(EmgStreamSpec(settings.emg.stream_name, settings.emg.source_id,
                                             settings.emg.host or None, n, settings.emg.rate_hz),
                               resolve_timeout_s=settings.emg.timeout_s,
                               channel_names=tuple(names.get(i + 1, f"ch{i + 1}") for i in range(n)))
            emg.open()
            stack.callback(emg.close)
        stim = None if no_stimulation else from_spec(spec)
        gkw = {"simulated_profile_override": allow_simulated_profile} if allow_simulated_profile else {}
        session = LiveSession(settings, profile, record, control, link, record_path, emg=emg, stimulator=stim,
                              injector=injector, out=out, session_text=session_text, lsl_out=lsl_out,
                              governor_kw=gkw, overrides=overrides)
        session.start()
        yield session
    finally:
        if session is not None:
            session.stop("end of the session")
        stack.close()
