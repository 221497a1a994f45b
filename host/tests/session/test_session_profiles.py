"""The shipped example profiles run a session as they are (review 35525ed finding 18: the pulse-width profile
had three channels and no EMG map, so every session refused it)."""
import pytest

from alfs.model.parameters import MUSCLE_NAMES
from alfs.session.build import emg_map
from alfs.session.devices import emg_channel_count
from alfs.session.settings import SessionSettings
from alfs.sim.sensor import REPO_ROOT
from alfs.stim.profile import load_profile
from alfs.stim.rehastim2 import REHASTIM2_LIMITS

PROFILES = sorted((REPO_ROOT / "profiles").glob("*.toml"))


@pytest.mark.parametrize("path", PROFILES, ids=[p.name for p in PROFILES])
@pytest.mark.parametrize("fusion", ["assist_as_needed", "full"])
def test_every_shipped_profile_covers_the_driven_muscles_and_the_emg_map(path, fusion):
    profile = load_profile(path, REHASTIM2_LIMITS)
    # the controller may drive each of the six muscles (alfs.model.parameters): each needs a channel
    assert sorted(c.muscle for c in profile.channels) == sorted(MUSCLE_NAMES)
    settings = SessionSettings().changed({("control", "fusion"): fusion, ("emg", "stream_name"): "amp",
                                          ("emg", "source_id"): "amp-1"})       # EMG enabled (the default)
    n = emg_channel_count(settings, profile)
    mapping, mvc = emg_map(settings, profile, set(MUSCLE_NAMES), n, profile.emg.units or "mV")
    assert sorted(mapping) == sorted(MUSCLE_NAMES) and len(mvc) == n and all(m > 0 for m in mvc)


def test_demo_accounting_caps_are_recomputed_from_the_profile():
    """Review 35525ed finding 9: run-demo's "0 above a cap" compared with `governor.caps`, the numbers under
    test. The accounting's caps are recomputed from the profile; hand values from profiles/*.toml: ch 1 AD 45
    (14 uC / 300 us = 46.7 does not bind), PD 48, PM 45 (13.5 uC / 300 us binds below 50), LBB 35, LOTB 40,
    LATB 38; pulse-width modulation: the fixed currents."""
    import numpy as np
    from alfs.session.demo import profile_caps_ma
    cur = load_profile(REPO_ROOT / "profiles" / "sim_participant.toml", REHASTIM2_LIMITS)
    assert np.array_equal(profile_caps_ma(cur, REHASTIM2_LIMITS), [45, 48, 45, 35, 40, 38])
    pw = load_profile(REPO_ROOT / "profiles" / "sim_participant_pulse_width.toml", REHASTIM2_LIMITS)
    assert np.array_equal(profile_caps_ma(pw, REHASTIM2_LIMITS), [c.current_ma for c in pw.channels])
