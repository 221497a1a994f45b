"""The governor re-run of `alfs replay` reproduces a recorded FAULT state, also one latched while DISARMED
(a stale force during the MVC step, before the demo's auto-arm, which then stays refused): before, the re-run
disarmed instead and every such command was a `governor_state` mismatch. Reference: the recorded states are
written by hand; the governed values must be zero wherever the recording is not armed."""
import numpy as np

from alfs.session.governor_replay import replay_governor
from alfs.sim.sensor import REPO_ROOT
from alfs.stim.profile import load_profile
from alfs.stim.rehastim2 import REHASTIM2_LIMITS


def test_recorded_fault_while_disarmed_and_armed_is_reproduced():
    prof = load_profile(REPO_ROOT / "profiles" / "sim_participant.toml", REHASTIM2_LIMITS)
    muscles = [c.muscle for c in prof.channels]
    states = ["disarmed", "fault", "fault", "armed", "armed", "fault", "fault"]
    t = np.arange(len(states)) * 0.0125 + 100.0
    n_ch = len(prof.channels)
    commands = {"tick_index": np.arange(len(states)), "t_host_s": t, "state": np.array(states),
                "governed_ma": np.zeros((len(states), n_ch)),
                "pulse_width_us": np.tile([c.pulse_width_us for c in prof.channels], (len(states), 1))}
    events = [{"source": "governor", "code": "arm", "t_host_s": t[3] - 0.005}]
    targets = {i: tuple(0.0 for _ in muscles) for i in range(len(states))}     # zero targets: zero output
    rep = replay_governor(prof, REHASTIM2_LIMITS, 0.1, commands, events, targets, muscles)
    assert rep.mismatches["governor_state"] == 0, list(zip(states, rep.states))
    assert rep.mismatches["governed_ma"] == 0
