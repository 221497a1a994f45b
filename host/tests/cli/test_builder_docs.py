"""The builder docs say what the tools print and agree with each other on the numbers (review 35525ed,
finding 24).

References: the tool's own messages (`alfs.protocol.health.describe_chip_condition`, what
check-sensor prints), and a hand calculation from the HX711 datasheet (90 nV rms at 80 SPS, gain 128;
one count = 0.5 AVDD / gain / 2^23) at the 4.30 V excitation wiring.md derives for common boards.
"""
import re
from pathlib import Path

import pytest

from alfs.protocol.health import ChipCondition, describe_chip_condition

DOCS = Path(__file__).resolve().parents[3] / "docs"


def _step3_table():
    text = (DOCS / "bringup.md").read_text()
    section = text[text.index("## 3. Bench test over USB"):text.index("## 4.")]
    return [line for line in section.splitlines() if line.startswith("| `")]


@pytest.mark.parametrize("cond", [ChipCondition.RATE_10SPS, ChipCondition.DOUT_STUCK_LOW, ChipCondition.NO_DATA,
                                  ChipCondition.CONSTANT_VALUE, ChipCondition.SATURATED])
def test_bringup_table_uses_the_words_the_tool_prints(cond):
    printed = describe_chip_condition(0, cond)
    headline = printed.split(": ", 1)[1].split(":")[0].split(".")[0]      # "no data (TIMEOUT flag)" ...
    headline = re.sub(r" \(\d+\.\d Hz measured\)", "", headline)
    rows = [r for r in _step3_table() if headline in r.split("|")[1]]
    assert len(rows) == 1, (headline, _step3_table())


def test_noise_and_counts_per_newton_agree_across_the_docs():
    avdd_v, gain, rated_n, mv_per_v = 4.30, 128, 490.3, 1.0e-3
    volts_per_count = 0.5 * avdd_v / gain / 2 ** 23
    noise_counts = 90e-9 / volts_per_count
    counts_per_n = mv_per_v * avdd_v / rated_n / volts_per_count
    assert round(noise_counts) == 45 and round(counts_per_n, -1) == 4380
    assert round(90e-9 / (0.5 * 5.0 / gain / 2 ** 23), 1) == 38.7                    # the simulated 5 V board
    cal = (DOCS / "calibration.md").read_text()
    wiring = (DOCS / "wiring.md").read_text()
    for text in (cal, wiring):
        assert "45 counts rms" in text and "4380 counts/N" in text
    assert "38.7 counts" in cal and "38.6" not in cal   # 90 nV / 2.328 nV = 38.65
    # the stability defaults quoted as multiples and newtons of those figures
    assert f"{400 / 45:.1f}" in cal and f"{400 / 4380:.3f} N" in cal and f"{300 / 4380:.3f} N" in cal


def test_bringup_intro_names_the_usb_steps():
    text = (DOCS / "bringup.md").read_text()
    intro = text[:text.index("| step |")]
    assert "steps 1–6, which use USB" in intro
    table = text[text.index("| step |"):text.index("Ports below")]
    usb_steps = [line for line in table.splitlines() if re.match(r"\| [1-6] \|", line)]
    assert len(usb_steps) == 6 and "battery" in next(l for l in table.splitlines() if l.startswith("| 7 |"))
