"""Helpers for the stimulation tests (imported by name: pytest puts this folder on sys.path)."""
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[3]
PROFILE_CURRENT = REPO / "profiles" / "sim_participant.toml"
PROFILE_PULSE_WIDTH = REPO / "profiles" / "sim_participant_pulse_width.toml"


class FakeClock:
    """A clock the test moves by hand (s)."""

    def __init__(self, t: float = 1000.0):
        self.t = float(t)

    def __call__(self) -> float:
        return self.t

    def advance(self, dt: float) -> float:
        self.t += dt
        return self.t


def wait_for(cond, timeout_s: float = 5.0, what: str = "condition", poll_s: float = 0.01):
    """Poll ``cond()`` until it returns something true (returned) or ``timeout_s`` passes (AssertionError)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = cond()
        if value:
            return value
        time.sleep(poll_s)
    raise AssertionError(f"timed out waiting for {what}")
