"""The MVC step at session start on the simulated chain (`alfs demo --mvc-step`): the simulated person
contracts each muscle fully in turn (amplifier activation 1) and the session finds the level of the simulated
MVC; the levels are recorded (events, session/mvc_levels, attribute) and replay applies them where the session
did (decisions reproduced exactly).

Known answer: at activation 1 a channel of the simulated amplifier is Gaussian noise of rms `mvc_rms_v` with
the Shwedyk spectrum; through the session's causal band-pass (power gain |H|^2) and full-wave rectification its
mean is sqrt(2/pi) * mvc_rms_v * sqrt(share of the spectrum the band-pass keeps). The highest 0.5 s mean lies
above it by the envelope's ripple (docs/emg.md: at most 20 % above; a 0.5 s mean of rectified noise has a
spread of ~6 %, so over a 3 s contraction a channel may read a few per cent below).
"""
import io
import json
import math

import numpy as np
from scipy import signal

from alfs.recording.reader import open_recording


def _causal_level(model, rms_v):
    from alfs.signals.emg import EmgChainConfig
    sos = EmgChainConfig().band_spec().design(model.rate_hz)
    f, h = signal.sosfreqz(sos, worN=20000, fs=model.rate_hz)
    s = model.spectrum(f)
    kept = np.trapezoid(s * np.abs(h) ** 2, f) / np.trapezoid(s, f)
    return math.sqrt(2 / math.pi) * rms_v * math.sqrt(kept)


def test_mvc_step_finds_the_simulated_mvc_and_replay_applies_it(tmp_path, product_elf):
    from alfs.emg.units import volts_per_unit
    from alfs.session.demo import run_demo
    from alfs.session.replay import replay
    from alfs.sim.emg_amplifier import EmgSignalModel

    res = run_demo(3.0, tmp_path / "demo", plain=True, report=False, stream=io.StringIO(), progress=False,
                   stimulator="sim", mvc_step=True, mvc_contract_s=3.0, mvc_rest_s=0.3)
    prof = res.profile
    mvc = prof.emg.mvc()
    per_v = volts_per_unit(prof.emg.units or "V", "units")
    chan = {c.channel - 1: c.muscle for c in prof.emg.channels}
    model = EmgSignalModel()
    with open_recording(res.paths["recording"]) as r:
        ev = r.log_events()
        rows = r.table("session/mvc_levels")
        levels = np.asarray(rows.mvc_v)
        attr = json.loads(r.attrs["mvc_step"])
    codes = [e.code for e in ev]
    assert codes.count("mvc_contract") == 6 and codes.count("mvc_relax") == 6 and codes.count("mvc_level") == 6
    assert any(e.code == "mvc_contract" and "contract maximally now" in e.message for e in ev)
    assert len(levels) == 1
    for i in range(6):
        m = chan[i]
        rms = mvc[m] * per_v / math.sqrt(2 / math.pi)          # the demo's amplitude for that channel
        ratio = levels[0, i] / _causal_level(model, rms)
        # the best-window method's known bias (+5..12 %, at most +20 %) and the spread of a 0.5 s mean of
        # rectified noise (CV ~6 % for this spectrum; 2.5 s searched): a channel may read up to 7 % low
        assert 0.93 <= ratio <= 1.2, (m, ratio)
        assert attr["levels_v"][m] == levels[0, i]
    rep = replay(res.paths["recording"], control=res.control)
    assert rep.exact, rep.mismatches
