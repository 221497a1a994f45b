"""`alfs stim-check`: the clinician's per-channel threshold procedure; writes a new profile version.

One channel at a time the intensity starts at zero and goes up one step per key press; the operator
marks the motor threshold (the first visible contraction) and then the maximum comfortable intensity
(as the person reports it). Keys:

=======================  ====================================================================
``+`` or space            one step up (``--step-ma``, or ``--step-us`` with pulse-width modulation,
                          whose first step goes to the device's shortest pulse, 20 µs on RehaStim2)
``t``                     mark the motor threshold at the present intensity
``m``                     mark the maximum comfortable intensity; the channel is done (zero)
``n``                     skip this channel (zero, its values unchanged)
anything else             STOP AT ONCE (zero, device stopped); nothing more is stimulated
=======================  ====================================================================

Everything goes through the governor (device limits, the search ceiling, the slew limit, the watchdog,
faults). A fault also stops at once. The measured values of the channels completed before a stop or a
fault are written; the profile's file gets the next version and the previous file is kept beside it
(`alfs.stim.profile.save_new_version`). With keys from a pipe or a file (``--keys``, for scripts and
tests) line ends are ignored and the end of the input stops the procedure like any other key.

Exit codes: 0 done, 3 stopped (a stop key, the end of the keys, Ctrl-C or a stimulation fault; the
channels completed before it are written), 2 a bad argument or file (as every alfs command).
"""
from __future__ import annotations

import dataclasses
import logging
import os
import select
import sys
import termios
import time
import tty
from pathlib import Path

from alfs.cli.options import float_range, positive_float
from alfs.errors import ConfigError, StimulatorError

log = logging.getLogger(__name__)

TICK_S = 0.025
"""Command period: 40 commands/s keep the governor's watchdog fed while the operator decides."""
EXIT_STOPPED = 3
"""The procedure was stopped (key, end of keys, Ctrl-C, fault); completed channels were written."""
MAX_STEP_MA = 5.0
"""Largest --step-ma (design value): about a tenth of a typical maximum comfortable current of upper-arm
surface stimulation (35-60 mA at 300 µs) and a quarter or less of the window between motor threshold and
maximum comfortable (~20-30 mA), so the comfort limit is approached in four or more key presses; a 25 mA step
would cross the whole window in one (docs/safety.md S18: one step per key)."""
MAX_STEP_US = 50.0
"""Largest --step-us (design value, the same reasoning: windows of ~200 µs between threshold and maximum
comfortable at a fixed current)."""
STEP_KEYS = ("+", " ")
CONTROL_KEYS = STEP_KEYS + ("t", "m", "n")


def register(subparsers):
    p = subparsers.add_parser(
        "stim-check", help="per-channel threshold procedure: find motor threshold and maximum comfortable",
        description="The clinician's procedure, one channel at a time: the intensity steps up on each key press, "
                    "the operator marks the motor threshold (t) and the maximum comfortable intensity (m); any "
                    "other key stops at once. The measured values are written to the profile as a new version "
                    "(the previous file is kept). Works on the simulated stimulators too.")
    p.add_argument("--profile", required=True, metavar="TOML", help="the person's stimulation profile")
    p.add_argument("--stimulator", required=True, metavar="SPEC",
                   help="rehastim2:/dev/ttyUSB0, canopen:slcan:/dev/ttyACM0:node=5, sim, ...")
    p.add_argument("--channels", metavar="LIST", help="channels to test, e.g. 1,3 (default: all of the profile)")
    p.add_argument("--step-ma", type=float_range(0.001, MAX_STEP_MA), default=1.0,
                   help=f"current step per key press (default 1 mA, at most {MAX_STEP_MA:g} mA)")
    p.add_argument("--step-us", type=float_range(0.001, MAX_STEP_US), default=10.0,
                   help=f"pulse-width step per key press with pulse-width modulation (default 10 us, at most "
                        f"{MAX_STEP_US:g} us)")
    p.add_argument("--ceiling", type=positive_float, metavar="VALUE",
                   help="highest intensity the search may reach, mA (or us); default: the channel's present "
                        "maximum comfortable + 10 mA (+ 50 us), within the device's limit")
    p.add_argument("--watchdog-ms", type=float_range(1.0, 250.0), default=100.0,
                   help="the governor's watchdog (default 100 ms, at most 250 ms)")
    p.add_argument("--operator", default="", help="who runs the procedure (written to the profile's history)")
    p.add_argument("--allow-simulated-profile", default=None, metavar="REASON",
                   help="use a profile marked simulated = true on a stimulator that may be real (refused "
                        "without it); bench tests without a person only")
    p.add_argument("--keys", metavar="FILE", help="read the keys from FILE ('-' for standard input) instead of "
                                                  "the terminal")
    p.set_defaults(func=run)


class KeySource:
    """Single key presses, without blocking: a terminal in cbreak mode, or a pipe/file read byte by byte."""

    def __init__(self, path: str | None):
        self._restore = None
        if path is None or path == "-":
            self.fd = sys.stdin.fileno()
            self._file = None
        else:
            try:
                self._file = open(path, "rb", buffering=0)
            except OSError as exc:
                raise ConfigError(f"--keys {path}: cannot read it: {exc.strerror or exc}") from exc
            self.fd = self._file.fileno()
        self.tty = os.isatty(self.fd)
        if self.tty:
            self._restore = termios.tcgetattr(self.fd)
            tty.setcbreak(self.fd)
        self.eof = False

    def poll(self) -> str | None:
        """One key if one is waiting, None if none; "" at the end of a pipe or file."""
        if self.eof:
            return ""
        while True:
            r, _, _ = select.select([self.fd], [], [], 0)
            if not r:
                return None
            b = os.read(self.fd, 1)
            if not b:
                self.eof = True
                return ""
            ch = b.decode("latin-1")
            if not self.tty and ch in "\r\n":
                continue
            return ch

    def close(self) -> None:
        if self._restore is not None:
            termios.tcsetattr(self.fd, termios.TCSADRAIN, self._restore)
            self._restore = None
        if self._file is not None:
            self._file.close()


def _say(text: str) -> None:
    print(text, flush=True)


def _channels(arg: str | None, profile) -> list[int]:
    if not arg:
        return list(profile.channel_numbers)
    out = []
    for part in arg.split(","):
        try:
            ch = int(part)
        except ValueError:
            raise ConfigError(f"--channels {arg!r}: expected channel numbers separated by commas") from None
        if ch not in profile.channel_numbers:
            raise ConfigError(f"--channels: channel {ch} is not in the profile (channels {profile.channel_numbers})")
        out.append(ch)
    return out


def run(args) -> int:
    from alfs.stim.faults import FaultKind
    from alfs.stim.governor import Governor, GovernorState
    from alfs.stim.profile import load_profile, save_new_version
    from alfs.stim.stimulator import from_spec

    stimulator = from_spec(args.stimulator)
    limits = stimulator.limits
    path = Path(args.profile)
    profile = load_profile(path, limits)
    mod = profile.modulation
    unit = profile.unit
    step = args.step_ma if mod == "current" else args.step_us
    grid = limits.current_step_ma if mod == "current" else limits.pulse_width_step_us
    if not step > 0 or abs(step / grid - round(step / grid)) > 1e-9:
        raise ConfigError(f"--step-{'ma' if mod == 'current' else 'us'} {step:g}: expected a positive multiple of "
                          f"the {limits.name}'s resolution ({grid:g} {unit})")
    channels = _channels(args.channels, profile)
    device_max = limits.current_ma[1] if mod == "current" else limits.pulse_width_us[1]
    device_min = 0.0 if mod == "current" else limits.pulse_width_us[0]   # the first step goes at least there
    margin = 10.0 if mod == "current" else 50.0

    # The search profile: the channel caps become the search ceilings, no start ramp (the steps are the ramp).
    ceilings = {}
    search_channels = []
    for c in profile.channels:
        lo, hi = c.range_(mod)
        ceiling = min(device_max, args.ceiling if args.ceiling is not None else hi + margin)
        charge_cap = c.charge_cap(mod)
        if charge_cap is not None:          # the person's charge ceiling holds during the search too
            ceiling = min(ceiling, charge_cap)
        ceiling = int(ceiling / grid + 1e-9) * grid
        if ceiling <= step:
            flag = f"--step-{'ma' if mod == 'current' else 'us'} {step:g}"
            if args.ceiling is not None:
                raise ConfigError(f"--ceiling {args.ceiling:g} {unit} (channel {c.channel}: {ceiling:g} {unit} "
                                  f"within the device and charge limits): must be above one step ({flag})")
            raise ConfigError(f"{flag}: the search ceiling of channel {c.channel} ({c.muscle}) is {ceiling:g} {unit} "
                              f"(its maximum comfortable {hi:g} + {margin:g} {unit}, within the device and charge "
                              f"limits): the step must be below it; use a smaller step or give --ceiling")
        ceilings[c.channel] = ceiling
        fields = {}
        if mod == "current":
            fields.update(threshold_ma=min(lo, ceiling / 2), max_comfortable_ma=ceiling)
        else:
            fields.update(threshold_us=min(lo, ceiling / 2), max_comfortable_us=ceiling)
        search_channels.append(dataclasses.replace(c, **fields))
    search = dataclasses.replace(profile, channels=tuple(search_channels), ramp_s=0.0, source=f"{path} (search)")

    keys = KeySource(args.keys)
    measured: dict[int, tuple[float, float]] = {}
    stopped_by = None
    gov = Governor(search, stimulator, watchdog_s=args.watchdog_ms / 1000.0,
                   simulated_profile_override=args.allow_simulated_profile)
    if profile.simulated:
        _say(f"note: {path} is a simulated participant's profile (simulated = true): "
             + (f"the stimulator is simulated ({gov.simulated_device})" if gov.simulated_device else
                f"ON A STIMULATOR THAT MAY BE REAL, by the operator's override: {gov.simulated_profile_override}")
             + "; the written version stays simulated")
    try:
        gov.open()
        who = args.operator or "operator"
        gov.arm(f"stim-check by {who}: channels {channels}")
        for ch in channels:
            c = profile.channel(ch)
            lo, hi = c.range_(mod)
            _say(f"channel {ch} ({c.muscle}{', ' + c.electrode if c.electrode else ''}): profile v{profile.version} "
                 f"threshold {lo:g} {unit}, max comfortable {hi:g} {unit}; search ceiling {ceilings[ch]:g} {unit}")
            _say("  keys: + or space = step up, t = motor threshold, m = max comfortable, n = skip, "
                 "anything else = STOP")
            value = 0.0
            threshold = None
            while True:
                try:
                    cmd = gov.command_intensities({ch: value}, time.monotonic())
                except KeyboardInterrupt:
                    stopped_by = "stopped by Ctrl-C"
                    break
                if gov.state is not GovernorState.armed:
                    stopped_by = gov.faults[0].message if gov.faults else f"governor {gov.state.value}"
                    break
                try:
                    time.sleep(TICK_S)
                except KeyboardInterrupt:   # the governor's SIGINT handler has already zeroed everything
                    stopped_by = "stopped by Ctrl-C"
                    break
                governed = cmd.governed[profile.channel_numbers.index(ch)]
                delivered = governed.current_ma if mod == "current" else (
                    governed.pulse_width_us if governed.current_ma > 0 else 0.0)
                ack = gov.last_ack
                confirmed = ack is not None and ack.setpoints == cmd.governed
                if not confirmed or delivered != min(value, ceilings[ch]):
                    continue      # the device has not yet confirmed the present step: keys wait
                key = keys.poll()
                if key is None:
                    continue
                if key in STEP_KEYS:
                    if value + step > ceilings[ch] + 1e-9:
                        _say(f"  at the search ceiling ({ceilings[ch]:g} {unit}): mark m, skip n, or stop")
                        continue
                    value = max(value + step, device_min)
                    _say(f"  {value:g} {unit}")
                elif key == "t":
                    if delivered <= 0:
                        _say("  the intensity is zero: step up before marking the threshold")
                        continue
                    threshold = delivered
                    _say(f"  motor threshold marked at {threshold:g} {unit}")
                elif key == "m":
                    if threshold is None or delivered <= threshold:
                        _say("  mark the motor threshold (t) first, at an intensity below the maximum")
                        continue
                    measured[ch] = (threshold, delivered)
                    _say(f"  maximum comfortable marked at {delivered:g} {unit}; channel {ch} done")
                    break
                elif key == "n":
                    _say(f"  channel {ch} skipped (its values unchanged)")
                    break
                else:
                    what = "the end of the key input" if key == "" else f"key {key!r}"
                    gov.fault(FaultKind.operator_stop, f"stim-check: {what} on channel {ch}")
                    stopped_by = f"stopped by {what} on channel {ch}"
                    break
            if stopped_by:
                break
            gov.command_intensities({}, time.monotonic())      # channel done: zero before the next one
    finally:
        keys.close()
        gov.close()

    if stopped_by:
        _say(f"STIMULATION STOPPED: {stopped_by}")
    if not measured:
        _say(f"no channel completed: {path} unchanged")
        return EXIT_STOPPED if stopped_by else 0
    new = profile
    changes = []
    for ch, (t_val, m_val) in measured.items():
        old_lo, old_hi = profile.channel(ch).range_(mod)
        if mod == "current":
            new = new.with_channel(ch, threshold_ma=t_val, max_comfortable_ma=m_val)
        else:
            new = new.with_channel(ch, threshold_us=t_val, max_comfortable_us=m_val)
        changes.append(f"channel {ch} threshold {old_lo:g}->{t_val:g} {unit}, max comfortable {old_hi:g}->{m_val:g} "
                       f"{unit}")
    new.check_device(limits)
    saved = save_new_version(new, path, f"stim-check{' by ' + args.operator if args.operator else ''}: "
                                        + "; ".join(changes))
    _say(f"profile written: {saved.path} version {saved.profile.version}"
         + (f" (version {profile.version} kept as {saved.archived})" if saved.archived else ""))
    for line in changes:
        _say(f"  {line}")
    return EXIT_STOPPED if stopped_by else 0
