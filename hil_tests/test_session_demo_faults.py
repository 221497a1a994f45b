"""The demo never clears a fault by itself (review 35525ed finding 22): a fault latched before the auto-arm
countdown ends keeps the demo disarmed (the simulated RehaStim2's own log shows no stimulation) and is
recorded; `alfs demo` then does not say "OK". Each demo run publishes its simulated amplifier under its own
source id, so two demos on one machine do not see each other's outlet as an impostor."""
import io
import json
import math
import os

from alfs.recording.reader import open_recording
from alfs.session.analysis import SessionData
from alfs.session.faults import FaultInjector, Injection


def test_a_fault_before_the_countdown_ends_keeps_the_demo_disarmed(tmp_path, product_elf):
    from alfs.session.demo import COUNTDOWN_S, run_demo
    inj = FaultInjector([Injection("tick", at_s=0.5, value=math.nan, message="test: a controller fault at 0.5 s")])
    out = io.StringIO()
    res = run_demo(COUNTDOWN_S + 3.0, tmp_path, plain=True, report=False, stream=out, progress=False, injector=inj)
    text = out.getvalue()
    assert "demo: NOT arming: a fault was latched before the countdown ended" in text, text[-2000:]
    t, cur = res.device_updates()
    assert len(t) and cur.max() == 0, "the device stimulated although the fault was never acknowledged"
    with open_recording(res.paths["recording"]) as r:
        events = r.table("events/log").rows()
        settings = json.loads(r.attrs["session_settings"])
    assert [e for e in events if e["code"] == "auto_arm_refused"]
    assert not [e for e in events if e["kind"] == "operator" and "auto-armed" in e["message"]]
    assert SessionData.load(res.paths["recording"]).faults()          # what `alfs demo` refuses to call OK
    sid = settings["emg"]["source_id"]
    assert sid.startswith("alfs-sim-emg-demo-") and f"-{os.getpid()}-" in sid     # this run's own source id


def test_two_demo_runs_get_different_source_ids():
    from alfs.session.demo import demo_source_id
    assert demo_source_id("x") != demo_source_id("x")
