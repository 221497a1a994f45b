"""When `alfs session` refuses to arm, and what it records and prints, run as a person runs it (the command
in its own process) on the simulated devices: the simulated ALFS (product firmware on the simulated Uno)
and the simulated RehaStim2 (its own process; its log is the reference for what was stimulated).

- a load on the pushrim during the start-up re-tare (review 35525ed finding 5): arming refused until a
  re-tare within the record's limit (key r, the rim unloaded); the summary's peak force is |force|;
- the sensor's supply at the brown-out level (finding 7; docs/safety.md E4: 4.45 V): a warning on the
  screen and in events/log, arming refused;
- the recording failed (finding 3: the file cannot grow, as on a full disk): arming refused for the rest of
  the session, the summary printed from memory and the failure named (finding 14);
- the command line's --stimulator is what the recording names (finding 12), and the summary's cap is the
  governor's (finding 13: PM 45 mA = 13.5 uC / 300 us, not the profile's 50 mA).
"""
import json
import resource
import signal

import pytest

from alfs.recording.reader import open_recording
from session_cli import Rig, write_pushes


@pytest.fixture(scope="module")
def tables(tmp_path_factory):
    from alfs.session.control import load_control
    from alfs.session.settings import SessionSettings
    d = tmp_path_factory.mktemp("tables")
    control = load_control(SessionSettings().changed({("emg", "enabled"): False, ("control", "fusion"): "full",
                                                       ("tables", "cache_dir"): str(d)}))
    return d, control


def events(path):
    with open_recording(path) as r:
        return r.table("events/log").rows(), dict(r.attrs)


def test_load_during_the_start_up_retare_refuses_arming_until_a_retare_within_the_limit(tmp_path, tables,
                                                                                         product_elf):
    d, control = tables
    # a hand resting on the rim (30 N / 10 N) for the first 6 s of board time, then the rim unloaded, then pushes
    csv = write_pushes(tmp_path / "p.csv", control, [("load", 6.0, 30.0, 10.0), ("rest", 16.0), ("pushes", 60)])
    with Rig(tmp_path, d, pushes_csv=csv) as rig:
        child = rig.run()
        child.wait_line("ARMING REFUSED until a re-tare within the limit", 40)
        child.wait_line("session started DISARMED", 20)
        child.key("a")
        child.wait_line("cannot arm: arming refused: the start-up re-tare moved the offset", 10)
        assert not [e for e in rig.outputs() if e["stimulating"]]
        child.wait_line("Ft=-30.0N Fr=-10.0N", 20)           # the load lifted: the re-tared view shows -30 N
        child.key("r")
        child.wait_line("re-tare done", 15)
        child.key("a")
        child.wait_line("armed by the operator", 10)
        rig.wait_stimulating(40)
        child.key("q")
        assert child.wait(30) == 0, child.err[-2000:]
        ev, attrs = events(tmp_path / "r.h5")
        codes = [e["code"] for e in ev]
        assert "arm_refused" in codes and "retare" in codes
        summary = child.text
        # the view showed about -30 N until the re-tare: the summary's peak is |force|
        peak_t = float(summary.split("peak |force| tangential ")[1].split(" N")[0])
        assert peak_t > 25.0, summary[-1500:]
        assert "ch 3 PM" in summary and "(cap 45 mA)" in summary, summary[-1500:]    # 13.5 uC / 300 us
        # replay applies the in-session re-tare at the frame the session did: the decisions are the same
        from alfs.session.replay import replay
        with open_recording(tmp_path / "r.h5") as r:
            assert len(r.table("session/retares")) == 1
        rep = replay(tmp_path / "r.h5", control=control)
        assert rep.n_ticks > 400 and rep.exact, rep.mismatches


def test_brown_out_supply_warns_records_and_refuses_arming(tmp_path, tables, product_elf):
    d, control = tables
    csv = write_pushes(tmp_path / "p.csv", control, [("rest", 10.0), ("pushes", 30)])
    with Rig(tmp_path, d, pushes_csv=csv, vcc_v=4.40) as rig:
        child = rig.run()
        line = child.wait_line("brown-out", 40)
        assert "4.4" in line
        child.wait_line("session started DISARMED", 20)
        child.key("a")
        child.wait_line("cannot arm: arming refused: the sensor's supply is at the brown-out level", 10)
        child.key("q")
        assert child.wait(30) == 0, child.err[-2000:]
        assert not [e for e in rig.outputs() if e["stimulating"]]
        ev, _ = events(tmp_path / "r.h5")
        assert [e for e in ev if e["code"] == "supply_critical"]
        assert [e for e in ev if e["code"] == "arm_refused"]


def _small_file_limit(limit_bytes):
    def f():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)         # a write beyond the limit fails with EFBIG
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit_bytes, limit_bytes))
    return f


def test_a_failed_recording_refuses_arming_and_the_summary_says_so(tmp_path, tables, product_elf):
    d, control = tables
    csv = write_pushes(tmp_path / "p.csv", control, [("rest", 10.0), ("pushes", 80)])
    with Rig(tmp_path, d, pushes_csv=csv) as rig:
        child = rig.run(preexec_fn=_small_file_limit(3_000_000))
        child.wait_line("session started DISARMED", 40)
        child.wait_line("RECORDING FAULT", 90)               # the file reached the limit: it cannot grow
        child.key("a")
        child.wait_line("cannot arm: arming refused: the recording failed", 10)
        child.key("q")
        rc = child.wait(30)
        assert rc == 2, (rc, child.err[-2000:])
        assert not [e for e in rig.outputs() if e["stimulating"]], "stimulated with nothing recorded"
        assert "RECORDING FAILED" in child.text, child.text[-2000:]
        assert "no control ticks recorded" not in child.err
        assert "failed" in child.err and "summary above" in child.err


def test_the_recording_names_the_stimulator_given_on_the_command_line(tmp_path, tables, product_elf):
    d, control = tables
    with Rig(tmp_path, d) as rig:
        wrong = rig.write_session(rig.sensor.port, "rehastim2:/dev/alfs-no-such-stimulator", name="w.toml")
        child = rig.run("--stimulator", f"rehastim2:{rig.device.port}", "--duration-s", "2", session_file=wrong)
        assert child.wait(60) == 0, child.err[-2000:]
        ev, attrs = events(tmp_path / "r.h5")
        assert attrs["stimulator"] == f"rehastim2:{rig.device.port}"
        settings = json.loads(attrs["session_settings"])
        assert settings["stimulation"]["stimulator"] == f"rehastim2:{rig.device.port}"
        assert json.loads(attrs["command_line_overrides"]) == {"--stimulator": f"rehastim2:{rig.device.port}"}
        assert [e for e in ev if e["code"] == "overrides"]
