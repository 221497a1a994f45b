"""The CANopen driver against the simulated node, in process on python-can's virtual bus.

The node is canopen's LocalNode with the profile's EDS (its PDO decoding comes from the EDS
mapping, not from the driver's packing). A sniffer on the same virtual channel sees every frame.
Waiting uses generous timeouts; what is checked is what happened and in which order, not how fast.
"""
import threading
import time
import uuid

import can
import pytest

from alfs.errors import (ConfigError, StimulatorError, StimulatorNackError, StimulatorSilentError,
                         StimulatorStoppedError)
from alfs.sim.canopen_node import SimulatedCanopenNode
from alfs.stim import canopen_profile as P
from alfs.stim.canopen_driver import CanopenStimulator, parse_spec
from alfs.stim.stimulator import Setpoint, from_spec
from stim_testkit import wait_for as _wait_for

NODE = 5


def wait_for(cond, timeout_s=3.0, what="condition"):
    return _wait_for(cond, timeout_s, what, poll_s=0.005)


class Sniffer(can.Listener):
    def __init__(self, channel):
        self.bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
        self.frames = []
        self._lock = threading.Lock()
        self.notifier = can.Notifier(self.bus, [self], timeout=0.05)

    def on_message_received(self, msg):
        with self._lock:
            self.frames.append((time.monotonic(), msg))

    def of(self, can_id):
        with self._lock:
            return [(t, m) for t, m in self.frames if m.arbitration_id == can_id]

    def close(self):
        self.notifier.stop()
        self.bus.shutdown()


@pytest.fixture
def channel():
    return f"alfs-test-{uuid.uuid4().hex[:8]}"


@pytest.fixture
def node(channel):
    with SimulatedCanopenNode(NODE, channel=channel) as sim:
        yield sim


@pytest.fixture
def sniffer(channel):
    s = Sniffer(channel)
    yield s
    s.close()


@pytest.fixture
def faults():
    return []


@pytest.fixture
def driver(channel, node, faults):
    drv = CanopenStimulator(parse_spec(f"virtual:node={NODE}:channel={channel}"))
    drv.set_fault_callback(lambda message, kind=None: faults.append((message, kind)))
    yield drv
    drv.close()


def opened(drv, channels=(1, 2, 3), frequency_hz=40.0):
    drv.open(frequency_hz, list(channels), timeout_s=2.0)
    return drv


def fault_with(faults, *fragments, kind=None):
    """The first fault message holding all fragments (an overloaded machine may add others before it)."""
    return next((m for m, k in faults if all(f in m for f in fragments) and (kind is None or k == kind)), None)


def rx(node):
    return node.log.of("rx_setpoint")


OVERLOAD = ("EMCY 0x8130", "EMCY 0x8100", "EMCY 0x8250", "no heartbeat", "left OPERATIONAL")


def rearm_if_overloaded(drv, exc):
    """The node and the host share this process: a starved host heartbeat (an overloaded machine) makes
    the node stop, rightly. Re-arm as the governor would; anything else is re-raised."""
    if not any(o in str(exc) for o in OVERLOAD):
        raise exc
    drv.stop()
    drv._reenable(drv._frequency_hz, drv._channels)


def write_until_applied(drv, setpoints, timeout_s=2.0):
    """Write the same setpoint each 10 ms until the node reports it applied at a SYNC."""
    want = {sp.channel: (P.current_to_raw(sp.current_ma), P.pulse_width_to_raw(sp.pulse_width_us)) for sp in setpoints}
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            drv._write(setpoints)
        except StimulatorStoppedError as exc:
            rearm_if_overloaded(drv, exc)
            continue
        time.sleep(0.01)
        got = {sp.channel: (P.current_to_raw(sp.current_ma), P.pulse_width_to_raw(sp.pulse_width_us))
               for sp in drv.applied()}
        if all(got[c] == (i, pw if i else 0) for c, (i, pw) in want.items()):
            return
    raise AssertionError(f"node never applied {setpoints}; applied {drv.applied()}")


# -- spec strings ------------------------------------------------------------------------------------
@pytest.mark.parametrize("rest, interface, channel, node_id, bitrate", [
    ("slcan:/dev/ttyACM0:node=5", "slcan", "/dev/ttyACM0", 5, 500_000),
    ("slcan:/dev/ttyACM0:node=5@250000", "slcan", "/dev/ttyACM0", 5, 250_000),
    ("slcan:/dev/serial/by-path/pci-0000:00:14.0-usb-0:1:1.0:node=0x10", "slcan",
     "/dev/serial/by-path/pci-0000:00:14.0-usb-0:1:1.0", 16, 500_000),
    ("virtual:node=5", "virtual", "alfs-canopen", 5, None),
    ("virtual:node=7:channel=bench", "virtual", "bench", 7, None),
])
def test_spec_strings(rest, interface, channel, node_id, bitrate):
    spec = parse_spec(rest)
    assert (spec.interface, spec.channel, spec.node_id, spec.bitrate) == (interface, channel, node_id, bitrate)


@pytest.mark.parametrize("rest, fragment", [
    ("socketcan:can0:node=5", "unknown CAN interface 'socketcan'"),
    ("slcan:/dev/ttyACM0", "missing node=N"),
    ("slcan:/dev/ttyACM0:node=0", "node=0 out of range"),
    ("slcan:/dev/ttyACM0:node=127", "0x7F is the host"),
    ("slcan:/dev/ttyACM0:node=five", "node='five' is not a number"),
    ("slcan:/dev/ttyACM0:node=5@123456", "bitrate 123456 not supported"),
    ("slcan:/dev/ttyACM0:node=5:speed=1", "unknown option(s) ['speed']"),
    ("slcan::node=5", "missing the serial port"),
    ("virtual:node=5@500000", "only applies to slcan"),
    ("virtual:/dev/ttyACM0:node=5", "takes no port"),
    ("slcan:/dev/ttyACM0:node=5:settle_s=-1", "settle_s='-1'"),
])
def test_bad_spec_strings_say_what_is_expected(rest, fragment):
    with pytest.raises(ConfigError) as err:
        parse_spec(rest)
    assert fragment in str(err.value) and f"canopen:{rest}" in str(err.value)


def test_registered_under_the_kind_canopen():
    drv = from_spec("canopen:virtual:node=9:channel=nothing-here")
    assert isinstance(drv, CanopenStimulator) and drv.node_id == 9


# -- open --------------------------------------------------------------------------------------------
def test_open_configures_the_node_as_the_profile_says(driver, node, sniffer, channel):
    opened(driver, frequency_hz=40.0)
    snap = node.snapshot()
    assert snap["nmt"] == "OPERATIONAL" and snap["state"] == "enabled"
    assert snap["cycle_period_us"] == 25_000                          # 1 / 40 Hz
    assert snap["consumer_raw"] == (0x7F << 16) | 100
    assert snap["producer_ms"] == 20                                  # docs/stimulator_canopen.md, Timing
    assert driver.status().open and not driver.status().stimulating
    time.sleep(0.5)
    hb = sniffer.of(0x700 + P.HOST_NODE_ID)
    syncs = sniffer.of(P.COB_SYNC)
    assert hb and all(bytes(m.data) == b"\x05" for _, m in hb)
    assert syncs and all(m.dlc == 0 for _, m in syncs)
    span = sniffer.frames[-1][0] - sniffer.frames[0][0]
    assert len(hb) / span == pytest.approx(40, rel=0.3)               # one heartbeat per 25 ms
    assert len(syncs) / span == pytest.approx(40, rel=0.3)            # SYNC at the stimulation frequency
    assert driver._bus._periodic_tasks == [], "no python-can periodic task on the host"


def test_open_fails_clearly_without_a_node(channel, faults):
    drv = CanopenStimulator(parse_spec(f"virtual:node={NODE}:channel={channel}"))
    t0 = time.monotonic()
    with pytest.raises(StimulatorSilentError) as err:
        drv.open(40.0, [1], timeout_s=0.3)
    assert time.monotonic() - t0 < 2.0
    assert f"no heartbeat from CANopen stimulator node {NODE}" in str(err.value) and "node=5" in str(err.value)
    assert not [t for t in threading.enumerate() if t.name.startswith("alfs-canopen")]
    drv.close()


def test_a_node_of_another_profile_is_refused(channel):
    od = P.load_od(NODE)
    od[P.IDX_IDENTITY][2].default = 0x12345678
    with SimulatedCanopenNode(NODE, channel=channel, od=od):
        drv = CanopenStimulator(parse_spec(f"virtual:node={NODE}:channel={channel}"))
        with pytest.raises(StimulatorError) as err:
            drv.open(40.0, [1], timeout_s=1.0)
        assert "not an ALFS profile 1 stimulator" in str(err.value) and "0x12345678" in str(err.value)
        drv.close()


def test_a_node_with_narrower_limits_narrows_the_driver(channel):
    od = P.load_od(NODE)
    od[P.IDX_DEVICE_LIMITS][2].default = 800                          # 80.0 mA
    with SimulatedCanopenNode(NODE, channel=channel, od=od):
        drv = CanopenStimulator(parse_spec(f"virtual:node={NODE}:channel={channel}"))
        try:
            opened(drv, channels=[1])
            assert drv.limits.current_ma == (0.0, 80.0)
            assert CanopenStimulator.limits.current_ma == (0.0, 120.0)
            with pytest.raises(StimulatorError, match="outside the device's 0-80.0 mA"):
                drv._write([Setpoint(1, 100.0, 300)])
        finally:
            drv.close()


def test_a_node_claiming_wider_limits_is_refused(channel):
    od = P.load_od(NODE)
    od[P.IDX_DEVICE_LIMITS][2].default = 2000                         # 200 mA: not this profile
    with SimulatedCanopenNode(NODE, channel=channel, od=od):
        drv = CanopenStimulator(parse_spec(f"virtual:node={NODE}:channel={channel}"))
        with pytest.raises(StimulatorError, match="beyond profile 1 .maximum current"):
            drv.open(40.0, [1], timeout_s=1.0)
        drv.close()


def test_open_refuses_frequencies_and_channels_outside_the_device(driver):
    with pytest.raises(ConfigError, match="outside the CANopen stimulator's 20.0-100.0 Hz"):
        driver.open(10.0, [1])
    with pytest.raises(ConfigError, match="expected distinct channels 1-8"):
        driver.open(40.0, [1, 1])
    with pytest.raises(ConfigError, match="expected distinct channels 1-8"):
        driver.open(40.0, [9])


def test_sdo_error_replies_make_open_fail_naming_the_object(driver, node):
    node.set_error_replies(True)
    with pytest.raises(StimulatorNackError) as err:
        driver.open(40.0, [1], timeout_s=1.0)
    assert f"node {NODE}" in str(err.value) and "refused reading 0x1018sub2" in str(err.value)


# -- setpoints ---------------------------------------------------------------------------------------
def test_setpoints_arrive_exactly_and_are_applied_at_sync(driver, node):
    opened(driver, channels=(1, 2, 3, 6))
    for attempt in range(3):                                          # see rearm_if_overloaded
        t_start = node.clock()
        sent = []
        try:
            for i in range(60):
                sps = [Setpoint(1, 10.0 + 0.1 * i, 300), Setpoint(2, 0.0, 300), Setpoint(3, 120.0 - i, 20 + 2 * i),
                       Setpoint(6, 0.5 * i, 500)]
                ack = driver._write(sps)
                assert ack.setpoints == tuple(Setpoint(s.channel, round(s.current_ma, 6), float(s.pulse_width_us))
                                              for s in sps)
                sent.append(sps)
                time.sleep(0.004)
            break
        except StimulatorStoppedError as exc:
            rearm_if_overloaded(driver, exc)
    else:
        pytest.fail("the machine is too loaded: 3 runs cut short", pytrace=False)
    got = wait_for(lambda: (lambda ev: len(ev) >= 3 * 60 and ev)([e for e in rx(node) if e["t"] > t_start]),
                   what="all setpoints at the node")
    by_pdo = {k: [e for e in got if e["pdo"] == k] for k in (1, 2, 3)}
    assert not [e for e in got if e["pdo"] == 4], "no frame for a pair without configured channels"
    for k, events in by_pdo.items():
        assert len(events) == 60
        counters = [e["counter"] for e in events]
        assert all((b - a) & 0xFF == 1 for a, b in zip(counters, counters[1:]))
        for sps, e in zip(sent, events):
            want = {s.channel: s for s in sps}
            for ch, current_ma, pw_us, i_raw, pw_raw in e["channels"]:
                s = want.get(ch, Setpoint(ch, 0.0, 0.0))
                assert i_raw == round(s.current_ma * 10) and current_ma == pytest.approx(s.current_ma)
                assert pw_raw == round(s.pulse_width_us / 2) and pw_us == s.pulse_width_us
    write_until_applied(driver, sent[-1])
    assert driver.status().stimulating and driver.status().last_ack_host_s is not None


def test_values_off_the_grid_are_rounded_down_and_acknowledged_as_sent(driver, node):
    opened(driver, channels=[1])
    ack = driver._write([Setpoint(1, 12.34, 301)])
    assert ack.setpoints == (Setpoint(1, 12.3, 300.0),)
    e = wait_for(lambda: rx(node), what="the setpoint")[-1]
    assert e["channels"][0][3:] == [123, 150]


@pytest.mark.parametrize("bad, fragment", [
    (Setpoint(1, float("nan"), 300), "non-finite"),
    (Setpoint(1, -1.0, 300), "outside the device's 0-120.0 mA"),
    (Setpoint(1, 120.1, 300), "outside the device's 0-120.0 mA"),
    (Setpoint(1, 10.0, 10), "pulse width 10 us outside"),
    (Setpoint(1, 10.0, 600), "pulse width 600 us outside"),
    (Setpoint(4, 10.0, 300), "channel 4 is not configured"),
])
def test_refused_setpoints_zero_the_node(driver, node, bad, fragment):
    opened(driver, channels=[1, 2])
    write_until_applied(driver, [Setpoint(1, 20.0, 300), Setpoint(2, 20.0, 300)])
    with pytest.raises(StimulatorError) as err:
        driver._write([Setpoint(2, 20.0, 300), bad])
    assert fragment in str(err.value) and "all channels set to zero" in str(err.value)
    wait_for(lambda: [c[3] for c in rx(node)[-1]["channels"]] == [0, 0], what="a zero setpoint at the node")
    wait_for(lambda: not driver.status().stimulating, what="zero at the node")


# -- stop, close, re-enable ----------------------------------------------------------------------------
def test_stop_zeroes_the_node_at_once(driver, node, sniffer):
    opened(driver, channels=[1])
    write_until_applied(driver, [Setpoint(1, 30.0, 300)])
    driver.stop()
    wait_for(lambda: [m for _, m in sniffer.of(P.COB_NMT) if bytes(m.data) == bytes([P.NMT_STOP, NODE])],
             what="the NMT stop frame")
    zero = wait_for(lambda: [e for e in node.log.of("output") if e["reason"] == "NMT stop"], what="zero")
    assert zero[-1]["currents_ma"] == [0.0] * 8
    assert node.snapshot()["nmt"] == "STOPPED"
    assert not driver.status().stimulating
    driver.stop()                                                     # twice: harmless
    driver.close()
    driver.close()
    n = len(sniffer.of(0x700 + P.HOST_NODE_ID))
    time.sleep(0.1)
    assert len(sniffer.of(0x700 + P.HOST_NODE_ID)) == n, "no host heartbeat after close"
    with pytest.raises(StimulatorError, match="not open"):
        driver._write([Setpoint(1, 0.0, 300)])


def test_stop_is_sticky_until_the_governor_re_enables(driver, node):
    opened(driver, channels=[1])
    write_until_applied(driver, [Setpoint(1, 30.0, 300)])
    bus = driver._bus
    driver.stop()
    wait_for(lambda: node.snapshot()["nmt"] == "STOPPED", what="stopped")
    with pytest.raises(StimulatorStoppedError, match="is stopped .stop...: non-zero setpoint refused"):
        driver._write([Setpoint(1, 25.0, 300)])
    driver._write([Setpoint(1, 0.0, 300)])                            # zeros are always accepted
    assert node.snapshot()["currents_ma"] == [0.0] * 8
    driver._reenable(40.0, [1])
    assert driver._bus is bus, "same frequency and channels: the node is re-enabled, not the bus re-opened"
    assert not node.log.of("boot")[1:], "the node was not reset"
    write_until_applied(driver, [Setpoint(1, 25.0, 300)])
    assert node.snapshot()["state"] == "enabled"


def test_reenable_with_other_channels_re_opens(driver, node):
    opened(driver, channels=[1])
    driver.stop()
    driver._reenable(50.0, [1, 4])
    assert node.snapshot()["cycle_period_us"] == 20_000
    write_until_applied(driver, [Setpoint(1, 5.0, 300), Setpoint(4, 6.0, 300)])


# -- faults ------------------------------------------------------------------------------------------
def test_node_emcy_reaches_the_host_as_a_fault_with_an_operator_message(driver, node, faults):
    opened(driver, channels=[1])
    write_until_applied(driver, [Setpoint(1, 30.0, 300)])
    node.inject_fault(P.FaultCode.OUTPUT_STAGE)
    message = wait_for(lambda: fault_with(faults, "EMCY 0x2300", kind="stimulator_error"), what="the fault callback")
    assert "electrodes" in message and f"node {NODE}" in message
    assert driver.status().fault is not None
    with pytest.raises(StimulatorStoppedError, match="EMCY 0x2300"):   # stopped by the fault itself
        driver._write([Setpoint(1, 30.0, 300)])
    driver.stop()                                                     # what the governor does on a fault
    driver._reenable(40.0, [1])                                       # after the operator re-arms
    write_until_applied(driver, [Setpoint(1, 20.0, 300)])
    assert node.snapshot()["fault"] == "NONE"


def test_node_heartbeat_loss_is_a_fault(driver, node, faults):
    opened(driver, channels=[1])
    node.set_heartbeat(False)
    wait_for(lambda: fault_with(faults, "no heartbeat", "expected every 20 ms", kind="stimulator_silent"),
             what="the fault callback")


def test_the_node_heartbeat_is_declared_missing_after_3_of_its_periods(driver, node, sniffer):
    """The node produces its heartbeat at the period the driver writes (0x1017, 20 ms: measured on the bus),
    and the driver declares it missing after 3 periods (60 ms), measured from the last heartbeat on the bus to
    the fault: soon enough that its stop reaches a silent node within the 100 ms budget (campaign can_silence,
    can_heartbeat)."""
    said = []
    driver.set_fault_callback(lambda message, kind=None: said.append((time.monotonic(), message, kind)))
    opened(driver, channels=[1])
    time.sleep(0.5)
    hb = [t for t, _ in sniffer.of(0x700 + NODE)]
    gaps = sorted(b - a for a, b in zip(hb[-20:], hb[-19:]))
    assert gaps[len(gaps) // 2] == pytest.approx(0.020, abs=0.004), gaps
    node.set_heartbeat(False)
    wait_for(lambda: [x for x in said if "no heartbeat" in x[1]], what="the fault callback")
    t_fault, message, kind = [x for x in said if "no heartbeat" in x[1]][0]
    last_hb = sniffer.of(0x700 + NODE)[-1][0]
    assert kind == "stimulator_silent" and "expected every 20 ms" in message
    # 60 ms + the driver's 5 ms check; the bus and this machine's scheduling may add a little
    assert 0.060 <= t_fault - last_hb <= 0.080, f"declared {1e3 * (t_fault - last_hb):.1f} ms after the last one"


def test_a_silent_node_is_a_fault(driver, node, faults):
    opened(driver, channels=[1])
    node.set_silence(True)
    wait_for(lambda: fault_with(faults, "no heartbeat"), what="the fault callback")


def test_node_bus_off_zeroes_the_node_and_is_a_fault(driver, node, faults):
    opened(driver, channels=[1])
    write_until_applied(driver, [Setpoint(1, 30.0, 300)])
    t = node.set_bus_off(True)
    zero = [e for e in node.log.of("output") if e["reason"] == "fault BUS_OFF"]
    assert zero and zero[0]["t"] == t and zero[0]["currents_ma"] == [0.0] * 8
    wait_for(lambda: fault_with(faults, "no heartbeat") or fault_with(faults, "left OPERATIONAL"),
             what="the fault callback")


def test_can_error_frames_are_a_fault(driver, sniffer, faults):
    opened(driver, channels=[1])
    sniffer.bus.send(can.Message(arbitration_id=0x20000004, is_error_frame=True, data=bytes(8)))
    wait_for(lambda: fault_with(faults, "CAN error frames", "termination", kind="stimulator_corrupt"),
             what="the fault callback")


# -- a hung host cannot stimulate ------------------------------------------------------------------------
def test_a_hung_control_loop_stops_pulses_at_the_next_sync(driver, node, faults):
    opened(driver, channels=[1])
    write_until_applied(driver, [Setpoint(1, 30.0, 300)])
    last_rx_t = rx(node)[-1]["t"]                                     # the loop "hangs" here; SYNC goes on
    wait_for(lambda: fault_with(faults, "0x8250"), what="the setpoint-timeout fault")
    pulses = [e["pulsed_ma"][0] for e in node.log.of("sync") if e["t"] > last_rx_t]
    assert len(pulses) >= 2 and pulses[1:] == [0.0] * (len(pulses) - 1), \
        "at most the SYNC right after the last setpoint may pulse"
    assert node.snapshot()["fault"] == "SETPOINT_TIMEOUT"


def test_a_repeated_stale_frame_does_not_stimulate(driver, node, sniffer):
    """What python-can's periodic sending of a setpoint would do after a hang: the node does not pulse."""
    opened(driver, channels=[1])
    write_until_applied(driver, [Setpoint(1, 30.0, 300)])
    last = [m for _, m in sniffer.of(P.cob_rpdo(1, NODE))][-1]
    task = sniffer.bus.send_periodic(can.Message(arbitration_id=last.arbitration_id, data=last.data,
                                                 is_extended_id=False), 0.005)
    try:
        wait_for(lambda: not driver.status().stimulating, what="no pulse with a stale counter")
        time.sleep(0.2)
        assert not driver.status().stimulating
        assert driver.node_status().statusword & P.Status.STALE_SETPOINT
        assert node.snapshot()["state"] == "enabled", "fresh frames keep arriving, only their counter is stale"
    finally:
        task.stop()


def test_public_methods_never_send_a_non_zero_current(driver, node, sniffer):
    public = {name for name in dir(CanopenStimulator) if not name.startswith("_") and callable(getattr(driver, name))}
    assert public == {"open", "stop", "status", "close", "set_fault_callback", "node_status", "applied"}, \
        "a new public method must be reviewed for the no-stimulation contract"
    opened(driver, channels=[1, 2, 3])
    driver.status(), driver.node_status(), driver.applied()
    driver.stop()
    driver.close()
    rpdos = [m for _, m in sniffer.frames if 0x200 <= m.arbitration_id - NODE <= 0x500
             and (m.arbitration_id - NODE) % 0x100 == 0]
    assert all(P.decode_rpdo(m.data)[1][0] == 0 and P.decode_rpdo(m.data)[2][0] == 0 for m in rpdos)
    assert not [e for e in node.log.of("output") if any(e["currents_ma"])]
