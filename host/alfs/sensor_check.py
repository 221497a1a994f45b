"""The bench test of a wired sensor (`alfs check-sensor`), as pure logic on received frames.

Two parts, both judged in device time (the samples' ``t_device_us``), so the same code runs on the
real board and on the simulated one at any speed:

* **health**: per chip, over a couple of seconds: samples, rate from the device timestamps, mean and
  noise of the raw counts, and the conditions the firmware flags (SAMPLE flags, HEALTH, STATUS):
  no data (unplugged / unpowered / PD_SCK stuck high), DOUT stuck low, 10 SPS (RATE pin low),
  saturated, constant value; plus the supply reading and the reset cause.
* **press each cell**: for every cell in turn, the counts of both chips before and while it is
  loaded in its working direction; the chip that moved, and its sign, against what the wiring
  (docs/wiring.md) must give: the cell's own chip, upwards.

No I/O: `alfs.cli.cmd_check_sensor` feeds it and prints what it returns.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from alfs.protocol import constants as C
from alfs.protocol.frames import HealthFrame, SampleFrame, StatusFrame
from alfs.protocol.health import (CHIP_NAMES, ChipCondition, chip_faults, chip_label, describe_chip_condition,
                                  describe_supply)

#: A press must move its chip by more than this many counts, and this many noise SDs, to count as a
#: move: 2000 counts is 0.46 N with the default 1 mV/V, 50 kg cells at gain 128 and the 4.30 V excitation of
#: common boards (4380 counts/N, docs/calibration.md), far below a finger's push, and far above the HX711's
#: noise (45 counts rms at 4.30 V; 38.7 on the simulated 5 V board; docs/wiring.md section 4).
MIN_MOVE_COUNTS = 2000.0
MIN_MOVE_SDS = 20.0
#: The other chip may follow by up to this share of the moved chip's change (cross-talk of a
#: pushrim's cells is a few %; more means both pairs see the cell: wiring or mounting).
MAX_CROSS_SHARE = 0.25
#: A chip at 80 SPS mode runs 70-100 Hz (its oscillator: 93.4 Hz seen); slower than this is wrong.
MIN_OK_RATE_HZ = 70.0


@dataclass
class ChipHealth:
    """What the health part found on one chip."""

    chip: int
    samples: int = 0
    markers: int = 0
    rate_hz: float | None = None
    firmware_rate_hz: float | None = None
    mean_counts: float | None = None
    sd_counts: float | None = None
    conditions: int = 0          # union of the condition bits seen (samples, markers, HEALTH)
    problems: list = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems


class ChipCollector:
    """Accumulates one chip's samples (device time) for `summarise`."""

    def __init__(self, chip: int):
        self.chip = chip
        self.t_us: list[int] = []
        self.values: list[int] = []
        self.markers = 0
        self.conditions = 0

    def add(self, frame: SampleFrame, t_device_us: int) -> None:
        self.conditions |= frame.condition & ~ChipCondition.SETTLING
        if frame.timeout:
            self.markers += 1
            return
        if frame.settling:
            return
        self.t_us.append(int(t_device_us))
        self.values.append(int(frame.value))


def summarise(col: ChipCollector, status: StatusFrame | None, health: HealthFrame | None) -> ChipHealth:
    """Judge one chip's collected samples (see the module docstring)."""
    h = ChipHealth(col.chip, samples=len(col.values), markers=col.markers)
    bits = col.conditions
    if health is not None:
        bits |= health.condition(col.chip) & ~ChipCondition.SETTLING
    if status is not None:
        h.firmware_rate_hz = status.rate_hz(col.chip)
    if len(col.t_us) >= 2 and col.t_us[-1] > col.t_us[0]:
        h.rate_hz = (len(col.t_us) - 1) * 1e6 / (col.t_us[-1] - col.t_us[0])
    if col.values:
        v = np.asarray(col.values, dtype=float)
        h.mean_counts = float(v.mean())
        h.sd_counts = float(v.std(ddof=1)) if len(v) > 1 else None
    if not col.values and not bits & ChipCondition.NO_DATA:
        bits |= ChipCondition.NO_DATA          # nothing at all, not even a marker: the same advice
    h.conditions = bits
    rate = h.firmware_rate_hz or h.rate_hz
    h.problems = [describe_chip_condition(col.chip, c, rate) for c in chip_faults(bits)]
    if not bits and rate is not None and rate < MIN_OK_RATE_HZ:
        h.problems.append(f"{chip_label(col.chip)}: converts at {rate:.1f} Hz, expected 80-95 Hz (80 SPS mode).")
    return h


def supply_problem(health: HealthFrame | None) -> str | None:
    """The supply warning of the last HEALTH frame (None if fine or not measured)."""
    return None if health is None else describe_supply(health.vcc_min_mv)


@dataclass(frozen=True)
class PressStep:
    """One cell to load: who presses what, and what the wiring must make of it."""

    label: str          # e.g. "tangential pair, cell 1"
    chip: int           # the chip the cell is wired to
    sign: int = +1      # the sign its counts must move by (docs/wiring.md: working direction -> up)

    def instruction(self) -> str:
        return (f"{self.label}: load it in its working direction (press it as the pushrim force would, "
                f"a firm push by hand) and hold")


#: The default bench test: every cell of both pairs, each loaded in its working direction.
DEFAULT_STEPS = (
    PressStep("tangential pair, cell 1", C.CHIP_TANGENTIAL),
    PressStep("tangential pair, cell 2", C.CHIP_TANGENTIAL),
    PressStep("radial pair, cell 1", C.CHIP_RADIAL),
    PressStep("radial pair, cell 2", C.CHIP_RADIAL),
)


@dataclass(frozen=True)
class PressResult:
    """What one press did."""

    step: PressStep
    delta_counts: tuple[float, float]
    moved_chip: int | None       # None: nothing moved enough
    moved_sign: int | None
    ok: bool
    message: str


def judge_press(step: PressStep, before_counts, during_counts, noise_sd_counts) -> PressResult:
    """Which chip moved, with which sign, and whether that is what `step` expects.

    Parameters
    ----------
    step : PressStep
    before_counts, during_counts : sequence of 2 float
        Mean raw counts of chips 0 and 1 before the press and while it is held.
    noise_sd_counts : sequence of 2 float or None
        Each chip's noise SD (from the health part), for the move threshold.
    """
    delta = tuple(float(during_counts[i]) - float(before_counts[i]) for i in (0, 1))
    thresholds = []
    for i in (0, 1):
        sd = noise_sd_counts[i] if noise_sd_counts and noise_sd_counts[i] else 0.0
        thresholds.append(max(MIN_MOVE_COUNTS, MIN_MOVE_SDS * float(sd)))
    score = [abs(delta[i]) / thresholds[i] for i in (0, 1)]
    moved = max((0, 1), key=lambda i: score[i])
    if score[moved] < 1.0:
        return PressResult(step, delta, None, None, False,
                           f"{step.label}: nothing moved (tangential {delta[0]:+.0f}, radial {delta[1]:+.0f} counts, "
                           f"less than {thresholds[step.chip]:.0f}): this cell is not connected to its HX711 "
                           f"(its wires, or the bridge completion), or it was not loaded.")
    sign = 1 if delta[moved] > 0 else -1
    other = 1 - moved
    saw = (f"{CHIP_NAMES[moved]} chip (HX711 #{moved}) moved {delta[moved]:+.0f} counts, "
           f"{CHIP_NAMES[other]} {delta[other]:+.0f}")
    if moved != step.chip:
        return PressResult(step, delta, moved, sign, False,
                           f"{step.label}: the {saw}: this cell is wired to the other HX711 "
                           f"(the tangential and radial cables or pairs are swapped).")
    if sign != step.sign:
        return PressResult(step, delta, moved, sign, False,
                           f"{step.label}: the {saw}: the wrong way. This cell's signal is reversed: "
                           f"swap its output wires (or its position in the bridge, docs/wiring.md).")
    if abs(delta[other]) > MAX_CROSS_SHARE * abs(delta[moved]):
        return PressResult(step, delta, moved, sign, False,
                           f"{step.label}: the {saw}: the other chip followed by "
                           f"{100 * abs(delta[other]) / abs(delta[moved]):.0f} % (more than "
                           f"{100 * MAX_CROSS_SHARE:.0f} %): both pairs see this cell (wiring or mounting).")
    return PressResult(step, delta, moved, sign, True, f"{step.label}: OK, the {saw}.")


def mean_in_window(t_us, values, t0_us: int, t1_us: int) -> float | None:
    """Mean of the values whose device time is in [t0_us, t1_us), or None if there are none."""
    sel = [v for t, v in zip(t_us, values) if t0_us <= t < t1_us]
    return float(np.mean(sel)) if sel else None


def finite(x) -> bool:
    return x is not None and math.isfinite(x)
