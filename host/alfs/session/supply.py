"""The sensor's supply voltage during a session: warn when the battery runs low, refuse arming at brown-out.

The ALFS reports its supply (the AVR's AVCC, from the 1.1 V bandgap) in a HEALTH frame about once a
second, with the lowest of its ten readings since the previous one (`HealthFrame.vcc_min_mv`). The levels
are `alfs.protocol.health`'s, the same `alfs stream` and `alfs check-sensor` use (docs/safety.md E4,
docs/power.md):

=========  ==================  ==========================================================================
level      vcc_min_mv          what the session does
=========  ==================  ==========================================================================
ok         >= 4600 mV          nothing
low        4450 - 4600 mV      a warning on the screen and in events/log (`supply_low`): charge soon
critical   < 4450 mV           a warning (`supply_critical`), and arming is refused while it lasts: the
                               board resets at about 4.3 V (brown-out fuse), so the force may stop at any
                               moment. An armed session is not stopped by the reading itself (the force
                               is still valid; a reset is a stale-force fault within 100 ms, row L1).
=========  ==================  ==========================================================================

A level gets worse at once and better only when the reading is `RECOVERY_MV` above the threshold
(the reading moves in ~22 mV steps and a battery does not recover by itself: without it one reading
near a threshold would flip the level every second). Pure logic: `step` is given the frame and the time.
"""
from __future__ import annotations

from dataclasses import dataclass

from alfs.protocol.health import SUPPLY_CRITICAL_MV, SUPPLY_LOW_MV, describe_supply

LEVELS = ("ok", "low", "critical")
RECOVERY_MV = 50
"""Hysteresis of a recovery (design value: about two steps of the reading)."""


@dataclass(frozen=True)
class SupplyChange:
    """A change of the supply level: the new `level`, the reading, the message (for the screen and the log)."""

    level: str
    vcc_mv: int
    t_s: float
    message: str

    @property
    def code(self) -> str:
        return f"supply_{self.level}"


def level_of(vcc_mv: int, previous: str = "ok") -> str:
    """The level of a reading, with the recovery hysteresis from `previous` (module docstring)."""
    raw = "critical" if vcc_mv < SUPPLY_CRITICAL_MV else "low" if vcc_mv < SUPPLY_LOW_MV else "ok"
    if LEVELS.index(raw) >= LEVELS.index(previous):
        return raw                                   # the same or worse: at once
    if vcc_mv >= SUPPLY_LOW_MV + RECOVERY_MV:
        return "ok"
    if vcc_mv >= SUPPLY_CRITICAL_MV + RECOVERY_MV:
        return "low"
    return previous


class SupplyMonitor:
    """The supply level of one session (module docstring)."""

    def __init__(self):
        self.level = "ok"
        self.vcc_mv = 0
        self.t_s = float("nan")

    def step(self, vcc_min_mv: int, t_s: float) -> SupplyChange | None:
        """One HEALTH frame's `vcc_min_mv` (0 = not measured yet: ignored); returns the change, if any."""
        if not vcc_min_mv:
            return None
        self.vcc_mv = int(vcc_min_mv)
        self.t_s = float(t_s)
        new = level_of(self.vcc_mv, self.level)
        if new == self.level:
            return None
        self.level = new
        if new == "ok":
            text = f"supply {self.vcc_mv / 1000:.2f} V: back above {SUPPLY_LOW_MV / 1000:.2f} V"
        else:
            text = describe_supply(self.vcc_mv) or f"supply {self.vcc_mv / 1000:.2f} V"
            if new == "critical":
                text += " Arming is refused until the supply is back above " \
                        f"{(SUPPLY_CRITICAL_MV + RECOVERY_MV) / 1000:.2f} V."
        return SupplyChange(new, self.vcc_mv, self.t_s, text)

    @property
    def arm_refusal(self) -> str:
        """Why arming is refused ('' = it is not)."""
        if self.level != "critical":
            return ""
        return (f"the sensor's supply is at the brown-out level ({self.vcc_mv / 1000:.2f} V < "
                f"{SUPPLY_CRITICAL_MV / 1000:.2f} V): the board may reset at any moment; charge or replace its "
                f"battery (docs/power.md)")
