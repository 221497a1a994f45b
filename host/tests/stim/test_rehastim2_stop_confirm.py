"""The RehaStim2 stop is confirmed (campaign scenario stim_nack_burst): a device that refuses the zero and
StopChannelListMode gets them again until it acknowledges one; a device that refuses every one of them is
no longer fed (not even keep-alives), so that its own watchdog (1.2 s after the last valid packet, ScienceMode2
description Table 7, modelled by alfs.sim.rehastim2_device) ends the output, and the operator is told to press
its stop NOW. What the device received and put out is read from the simulated device's own log."""
import time

from alfs.stim.faults import FaultKind
from alfs.stim.governor import GovernorState

from test_rehastim2_sim import (DEVICE_WATCHDOG_S, SLACK_S, armed_governor, device, keep_commanding_until_fault,  # noqa: F401
                                last_output, stopped_after)


def test_a_refused_stop_is_sent_again_until_the_device_confirms_the_zero(device, profile):
    gov = armed_governor(device, profile)
    try:
        device.command("error -2 3")          # the update, the zero and the Stop are refused
        f = keep_commanding_until_fault(gov)
        assert f.kind is FaultKind.stimulator_nack
        z = stopped_after(device, f.t_s)
        assert z is not None and z["t_s"] - f.t_s < SLACK_S, "the device never went to zero"
        # the device was sent the stop again after refusing it: 2 Stops received, the second accepted
        stops = [e for e in device.events("tx") if e["cmd"] == "StopChannelListModeAck" and e["t_s"] >= f.t_s - 0.01]
        assert [e["result"] for e in stops[:2]] == [-2, 0], stops
        assert [x.kind for x in gov.faults] == [FaultKind.stimulator_nack], "a confirmed stop is no further fault"
    finally:
        gov.close()
    assert not last_output(device)["stimulating"]


def test_a_device_refusing_every_stop_is_starved_and_the_operator_told_to_stop_it(device, profile):
    gov = armed_governor(device, profile)
    try:
        device.command("error -2 1000")
        keep_commanding_until_fault(gov)
        t0 = time.monotonic()
        while len(gov.faults) < 2 and time.monotonic() - t0 < 3.0:
            time.sleep(0.01)
        kinds = [x.kind for x in gov.faults]
        assert kinds == [FaultKind.stimulator_nack, FaultKind.stop_unconfirmed], gov.faults
        msg = gov.faults[1].message
        assert "NOW" in msg and "stop button" in msg and "switch" in msg and "1.2 s" in msg, msg
        assert gov.state is GovernorState.fault
        # the device stops by its own watchdog, 1.2 s after the last packet it received
        lapse = device.wait_for(lambda ev: [e for e in ev if e["ev"] == "watchdog_lapse"], timeout_s=4.0)[0]
        rx = [e for e in device.events("rx") if e["t_s"] <= lapse["t_s"]]
        assert lapse["stimulating_before"], "the device was still stimulating: only its watchdog stopped it"
        assert lapse["t_s"] - rx[-1]["t_s"] <= DEVICE_WATCHDOG_S + SLACK_S
        assert rx[-1]["cmd"] == "StopChannelListMode", f"fed after the unconfirmed stop: {rx[-3:]}"
        assert not last_output(device)["stimulating"]
        refusals = [e for e in device.events("tx") if e["cmd"] == "StopChannelListModeAck" and e["result"] == -2]
        assert len(refusals) == 3, "the stop was sent STOP_ATTEMPTS = 3 times"
    finally:
        gov.close()


def test_garbled_stop_acks_are_answered_by_sending_the_stop_again(device, profile):
    """Garbled acks confirm nothing; the stop is sent again at once and confirmed by the next ack, instead of
    the driver starving a device that heard the stop."""
    gov = armed_governor(device, profile)
    try:
        device.command("corrupt tx 3")        # the update's ack, the zero's and the Stop's
        f = keep_commanding_until_fault(gov)
        assert f.kind is FaultKind.stimulator_corrupt
        z = stopped_after(device, f.t_s)
        assert z is not None and z["t_s"] - f.t_s < SLACK_S
        time.sleep(0.3)
        assert [x.kind for x in gov.faults] == [FaultKind.stimulator_corrupt], gov.faults
        assert len([e for e in device.events("rx") if e["cmd"] == "StopChannelListMode" and e["t_s"] >= f.t_s]) == 2
    finally:
        gov.close()
