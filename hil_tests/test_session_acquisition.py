"""`alfs session --no-stimulation`: the same session without a stimulator records ALFS (and EMG) and the
pipeline's decisions; nothing can be armed; the recording has no stimulation tables."""
import time

import pytest

from alfs.calibration.record import CalibrationRecord
from alfs.errors import ConfigError
from alfs.link import SensorLink
from alfs.recording.reader import open_recording
from alfs.session.control import load_control
from alfs.session.runner import LiveSession
from alfs.session.settings import SessionSettings
from alfs.session.sim_cycle import CycleSchedule
from alfs.sim.sensor import REPO_ROOT, SimulatedSensor
from alfs.stim.profile import load_profile


def _acquisition_settings(tmp_path):
    """Settings without EMG or stimulator, the control tables, and 20 steady pushes written as the board's
    force profile (tmp_path/p.csv)."""
    s = SessionSettings().changed({("emg", "enabled"): False, ("control", "fusion"): "full",
                                   ("tables", "cache_dir"): str(tmp_path / "tables"), ("force", "stale_ms"): 300.0})
    control = load_control(s)
    CycleSchedule.steady(control.period_s, 20, rest_s=2.0).write_profile(tmp_path / "p.csv", control.cycle)
    return s, control


def _session(s, control, link, path):
    return LiveSession(s, load_profile(REPO_ROOT / "profiles" / "sim_participant.toml"),
                       CalibrationRecord.load(REPO_ROOT / "calibration" / "records" / "sim-default_example.json"),
                       control, link, path, out=lambda m: None)


def test_acquisition_only_records_and_cannot_arm(tmp_path, product_elf):
    s, control = _acquisition_settings(tmp_path)
    with SimulatedSensor(hold=True, profile_csv=tmp_path / "p.csv") as sim:
        link = SensorLink(sim.port)
        link.open()
        sim.release()
        sess = _session(s, control, link, tmp_path / "acq.h5")
        sess.start()
        assert sess.state == "acquisition" and sess.governor is None
        with pytest.raises(ConfigError, match="no stimulator"):
            sess.arm("try")
        time.sleep(4.0)
        summary = sess.stop("test end")
        link.close()
    assert summary.closed_cleanly and summary.ticks > 250 and summary.commands == 0
    with open_recording(tmp_path / "acq.h5") as r:
        assert "stim/commands" not in r.tables and len(r.table("pipeline/ticks")) == summary.ticks
        assert len(r.table("sensor/samples")) >= summary.samples[0] + summary.samples[1]
        assert r.attrs["stimulation"] in (False, 0)
        assert len(r.table("forces/samples")) > 250


def test_a_link_drop_during_a_session_is_in_its_recording(tmp_path, product_elf):
    """The session records the link's life as `alfs stream --record` does (docs/recording.md): link/events
    open, lost (with the reason), back; link/outages one row per outage, written when it ends, with the
    samples the link says it lost; link/counters. Before, the session wrote no link/events and its outages only
    at close (a kill -9 lost them all)."""
    s, control = _acquisition_settings(tmp_path)
    port_link = tmp_path / "rfcomm0"
    with SimulatedSensor(elf=product_elf, realtime=True, hold=True, profile_csv=tmp_path / "p.csv",
                         port_link=port_link) as sim:
        link = SensorLink(str(port_link), backoff_initial_s=0.05, backoff_max_s=0.2)
        link.open()
        sim.release()
        sess = _session(s, control, link, tmp_path / "acq.h5")
        sess.start()
        time.sleep(1.5)
        sim.set_link(False)
        time.sleep(0.8)
        sim.set_link(True)
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and not (link.stats.outages and link.stats.outages[-1].end_host_s):
            time.sleep(0.05)
        time.sleep(2.5)                                # > the recorder's flush interval: on disk while running
        outages = list(link.stats.outages)
        assert len(outages) == 1 and outages[0].end_host_s is not None, outages
        with open_recording(tmp_path / "acq.h5") as live:   # while the session writes it (SWMR reader)
            rows_live = len(live.table("link/outages"))
        summary = sess.stop("test end")
        link.close()
    assert rows_live == 1, "the outage was not in the file while the session ran (a kill -9 would lose it)"
    assert summary.closed_cleanly
    with open_recording(tmp_path / "acq.h5") as r:
        ev = r.table("link/events")
        kinds = [k.decode() if isinstance(k, bytes) else str(k) for k in ev.column("kind")]
        assert kinds[0] == "open" and kinds.count("lost") == 1 and kinds.count("back") == 1, kinds
        t_lost = ev.column("t_host_s")[kinds.index("lost")]
        assert abs(t_lost - outages[0].start_host_s) < 1e-6
        out = r.table("link/outages")
        assert len(out) == 1
        assert abs(out.column("start_host_s")[0] - outages[0].start_host_s) < 1e-6
        assert abs(out.column("end_host_s")[0] - outages[0].end_host_s) < 1e-6
        assert [int(v) for v in out.column("samples_lost")[0]] == [int(v) for v in outages[0].samples_lost]
        assert min(int(v) for v in outages[0].samples_lost) > 40         # 0.8 s at 80 and 93 SPS
        assert len(r.table("link/counters")) > 0
