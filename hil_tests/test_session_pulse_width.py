"""A pulse-width session (review 35525ed findings 13 and 18): the shipped pulse-width profile runs the demo's
session as it is, and the summary reports the modulated quantity (the pulse width, µs) against the governor's
cap, not the fixed current with `cap nan`. Hand caps from profiles/sim_participant_pulse_width.toml:
min(max comfortable, max charge / fixed current, 500 µs device limit): AD min(320, 12 uC / 40 mA = 300) = 300,
PD 330, PM 300, LBB 300, LOTB 280, LATB min(290, 9.8 uC / 35 mA = 280) = 280."""
import io
import re

from alfs.session.summary import summary_lines
from alfs.sim.sensor import REPO_ROOT

PW = REPO_ROOT / "profiles" / "sim_participant_pulse_width.toml"
HAND_CAPS_US = {1: 300, 2: 330, 3: 300, 4: 300, 5: 280, 6: 280}


def test_pulse_width_demo_summarises_widths_against_the_governors_caps(tmp_path, product_elf):
    from alfs.session.demo import run_demo
    res = run_demo(6.0, tmp_path, plain=True, report=False, stream=io.StringIO(), progress=False,
                   changes={("stimulation", "profile"): str(PW)})
    lines = summary_lines(res.paths["recording"])
    chans = [ln for ln in lines if re.match(r"\s+ch \d", ln)]
    assert len(chans) == 6, lines
    for ln in chans:
        m = re.match(r"\s+ch (\d) (\w+)\s+[\d.]+ s stimulating, peak\s+([\d.]+) µs \(cap (\d+) µs\)", ln)
        assert m, ln
        ch, peak, cap = int(m.group(1)), float(m.group(3)), int(m.group(4))
        assert cap == HAND_CAPS_US[ch], ln
        assert peak <= cap, ln
    assert any(float(re.search(r"peak\s+([\d.]+)", ln).group(1)) > 0 for ln in chans), "nothing stimulated"
