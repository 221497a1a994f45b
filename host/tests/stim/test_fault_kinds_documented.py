"""Every fault kind an operator can see is listed in docs/stimulation.md, and every kind listed there exists.

Reference: the list of kinds in docs/stimulation.md ("Kinds: ..."), which the operator's and the builder's
docs point to; a kind added in code without its line there (emg_clock and sensor_reset were) fails here.
"""
import re
from pathlib import Path

from alfs.stim.faults import FaultKind

DOC = Path(__file__).resolve().parents[3] / "docs" / "stimulation.md"


def _documented_kinds() -> set[str]:
    text = DOC.read_text(encoding="utf-8")
    start = text.index("Kinds: ")
    end = text.index("Driver exceptions map onto them", start)
    return set(re.findall(r"`([a-z_]+)`", text[start:end]))


def test_every_fault_kind_is_documented_and_no_other():
    in_code = {k.value[0] if isinstance(k.value, tuple) else k.value for k in FaultKind}
    documented = _documented_kinds()
    assert in_code - documented == set(), f"fault kinds missing from {DOC.name}: {sorted(in_code - documented)}"
    assert documented - in_code == set(), f"{DOC.name} lists kinds that do not exist: {sorted(documented - in_code)}"


def test_every_fault_kind_says_what_happened_and_what_to_do():
    for kind in FaultKind:
        text = kind.message("detail")
        assert "What to do" in text or "what to do" in text.lower(), (kind, text)
