"""An LSLAPICFG naming no readable file is refused before liblsl loads.

Reference: liblsl's own behaviour (api_config.cpp logs "LSLAPICFG file ... not found" and loads its default,
network-wide configuration): seen in a fault-campaign run whose session children ran in another folder than
the relative path was written for. The check runs in a child interpreter, so this test's pylsl is untouched.
"""
import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[3]

CODE = ("from alfs.emg.lsl_source import list_streams\n"
        "from alfs.errors import ConfigError\n"
        "try:\n    list_streams(0.1)\nexcept ConfigError as e:\n    print('REFUSED', e)\nelse:\n    print('RAN')\n")


def _run(cfg, cwd):
    env = dict(os.environ, LSLAPICFG=cfg)
    return subprocess.run([sys.executable, "-c", CODE], cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=60).stdout


def test_relative_config_from_another_folder_is_refused_naming_it(tmp_path):
    out = _run("hil_tests/lsl_loopback.cfg", tmp_path)
    assert out.startswith("REFUSED") and "LSLAPICFG=hil_tests/lsl_loopback.cfg" in out and "absolute" in out


def test_the_loopback_config_is_accepted():
    out = _run(str(REPO / "hil_tests" / "lsl_loopback.cfg"), REPO)
    assert out.startswith("RAN"), out
