"""The product firmware on the simulated Uno with the board's electrical faults (issue 13): each one
produces its named flag on the wire and its message in `alfs stream`, `alfs check-sensor` and
`alfs calibrate`; plus the supply reading, the watchdog marker and the board-id write.

References: the HX711 datasheet (10/80 SPS, settling 400/50 ms, DOUT high after the 25th pulse, DOUT
low = ready), the ATmega328P datasheet (pull-up, bandgap 1.1 V, watchdog interrupt-and-reset mode,
EEPROM), docs/protocol.md, and the harness's truth log (every conversion the model produced).
"""
import subprocess
import sys

import numpy as np
import pytest

from alfs.cli import EXIT_CHECK_FAILED
from alfs.link import SensorLink
from alfs.protocol import (CommandCode, HealthFrame, IdentifyFrame, ReplyFrame, SampleFrame, StatusFrame,
                           encode_command, encode_set_board_id)
from alfs.protocol import constants as C
from alfs.protocol.health import ChipCondition, describe_chip_condition
from alfs.sim.sensor import SimulatedSensor
from simuno_helpers import FrameCollector, read_truth

SEQ_MOD = 1 << 16
NOMINAL_PERIOD_US = 12_500


def run_board(product_elf, tmp_path, until_us, actions=(), **kw):
    """Run the firmware (fast) until `until_us` after the last action, applying `actions`
    [(delay_us, fn(sim))] on the way, each `delay_us` after the previous one took effect (the fast
    simulator runs ahead of the host, so times are counted from what the harness reports);
    returns (collector, truth rows, final stats, the simulated times the actions took effect).
    (The device clock, micros(), is ~0.2 ms behind the simulator's: within the tests' margins.)"""
    truth = tmp_path / "truth.csv"
    done = []
    with SimulatedSensor(realtime=False, elf=product_elf, truth_log=truth, hold=True, **kw) as s:
        col = FrameCollector(s, s.open_serial(timeout_s=0.05))
        for delay_us, fn in actions:
            col.run_until((done[-1] if done else 0) + delay_us)
            done.append(fn(s))
        col.run_until((done[-1] if done else 0) + until_us)
        s.pause()
        col.drain()
        stats = s.stop()
    return col, read_truth(truth), stats, done


def samples_after(col, chip, t_us, markers=False):
    return [f for f in col.samples(chip, markers=markers) if f.t_us > t_us]


def healths(col):
    return col.of(HealthFrame)


# --- the named flags on the wire ---------------------------------------------------------------

def test_unplugged_chip_reads_not_ready_and_times_out(product_elf, tmp_path):
    """DOUT pull-up on: an unplugged cable reads high ("not ready"), so the chip times out, with no
    random samples; the other chip goes on; plugged back in, the chip powers up and settles."""
    col, rows, stats, at = run_board(product_elf, tmp_path, 1_500_000, actions=[
        (1_000_000, lambda s: s.set_fault(1, "unplugged")), (1_500_000, lambda s: s.set_fault(1, "none"))])
    t_out, t_back = at
    during = [f for f in col.samples(1) if t_out + 2000 < f.t_us < t_back]
    assert during == [], "samples from an unplugged chip (a floating DOUT read as data)"
    markers = [m for m in col.samples(1, markers=True) if t_out < m.t_us < t_back]
    assert markers and markers[0].t_us - t_out <= 3 * NOMINAL_PERIOD_US + 2 * 10_707 + 3000
    assert all(m.flags == C.FLAG_TIMEOUT for m in markers)
    gaps = np.diff([m.t_us for m in markers])
    assert np.all(np.abs(gaps - 3 * NOMINAL_PERIOD_US) < 3000)
    assert any(h.chip1_condition == ChipCondition.NO_DATA for h in healths(col))
    # the other chip: every conversion, in order
    zero = [f for f in col.samples(0) if t_out < f.t_us < t_back]
    assert len(zero) >= 0.99 * 80 * (t_back - t_out) / 1e6
    # back: settling (power-on reset, datasheet 50 ms), then clean samples, seq continues
    back = samples_after(col, 1, t_back)
    assert back and back[0].settling and not back[-1].settling and not back[-1].flags & 0x70
    unsettled = [r for r in rows if r["chip"] == 1 and r["ready_us"] > t_back and not r["settled"]]
    assert len(unsettled) >= 3


def test_chip_at_10_8_sps_is_named_and_never_timed_out(product_elf, tmp_path):
    """A board with RATE tied low: 10 SPS mode, this chip at 10.8 Hz. Firmware v1 flagged it TIMEOUT
    twice a sample and SETTLING always; v2 reads every conversion, flags RATE_10SPS, and settles
    for the datasheet's 400 ms."""
    col, rows, stats, at = run_board(product_elf, tmp_path, 6_000_000, rates_hz=(10.8, 93.4))
    assert col.samples(0, markers=True) == []
    frames = col.samples(0)
    produced = [r for r in rows if r["chip"] == 0]
    first = next(i for i, r in enumerate(produced) if r["clocked_out"])
    assert [f.value for f in frames] == [r["raw"] for r in produced[first:first + len(frames)]]
    assert len(frames) >= len(produced) - first - 1
    assert all(f.rate_10sps for f in frames[2:])
    for f, r in zip(frames, produced[first:]):
        if not r["settled"]:
            assert f.settling
        if r["ready_us"] > 400_000 + 100_000:
            assert not f.settling
    st = col.statuses()
    assert st[-1].faults(0) == 0
    assert all(s.rate_hz(0) == pytest.approx(10.8, rel=0.002) for s in st[1:])
    assert all(h.chip0_condition == ChipCondition.RATE_10SPS and h.chip1_condition == 0 for h in healths(col)[1:])


def test_dout_stuck_low_is_flagged_on_every_read(product_elf, tmp_path):
    """DOUT shorted to GND: the datasheet's 25th pulse cannot pull it high: every read is flagged
    DOUT_STUCK_LOW (and CONSTANT from the 16th), at no more than one per 10 ms; no TIMEOUT."""
    col, rows, stats, at = run_board(product_elf, tmp_path, 2_000_000, actions=[
        (1_000_000, lambda s: s.set_fault(1, "dout_low"))])
    t_fault, = at
    after = samples_after(col, 1, t_fault + 15_000)
    assert after and all(f.dout_stuck_low and f.value == 0 for f in after)
    assert all(f.constant for f in after[16:])
    rate = (len(after) - 1) * 1e6 / (after[-1].t_us - after[0].t_us)
    assert 60 <= rate <= 100.5, rate
    assert samples_after(col, 1, t_fault, markers=True) == []
    assert not any(f.dout_stuck_low for f in col.samples(0))
    assert healths(col)[-1].chip1_condition & ChipCondition.DOUT_STUCK_LOW
    assert stats["chips"][1]["fault"] == "dout_low" and stats["chips"][1]["dout_pin"] == 0


def test_dout_stuck_high_times_out(product_elf, tmp_path):
    col, rows, stats, at = run_board(product_elf, tmp_path, 1_500_000, actions=[
        (1_000_000, lambda s: s.set_fault(0, "dout_high"))])
    t_fault, = at
    assert [f for f in col.samples(0) if f.t_us > t_fault + 1000] == []
    markers = samples_after(col, 0, t_fault, markers=True)
    assert markers and markers[0].t_us - t_fault <= 3 * NOMINAL_PERIOD_US + 12_500 + 3000
    assert healths(col)[-1].chip0_condition == ChipCondition.NO_DATA
    assert col.statuses()[-1].faults(0) == 1


def test_chip_unpowered_mid_run_then_back(product_elf, tmp_path):
    """The chip's supply wire opens at 1 s (its DOUT clamped low by the pull-up through its input
    protection: DOUT_STUCK_LOW), comes back at 2 s (power-on reset: SETTLING, then clean data)."""
    col, rows, stats, at = run_board(product_elf, tmp_path, 1_200_000, actions=[
        (1_000_000, lambda s: s.set_fault(0, "unpowered")), (1_000_000, lambda s: s.set_fault(0, "none"))])
    t_off, t_on = at
    off = [f for f in col.samples(0) if t_off + 15_000 < f.t_us < t_on]
    assert off and all(f.dout_stuck_low for f in off)
    produced_off = [r for r in rows if r["chip"] == 0 and t_off + 1000 < r["ready_us"] < t_on]
    assert produced_off == []                          # an unpowered chip converts nothing
    on = samples_after(col, 0, t_on + 5000)
    assert on and on[0].settling and not on[-1].flags & ~C.FLAG_SETTLING & 0x7F
    assert not on[0].dout_stuck_low
    conds = [h.chip0_condition for h in healths(col)]
    assert any(c & ChipCondition.DOUT_STUCK_LOW for c in conds) and conds[-1] == 0


# --- supply, watchdog, board id ----------------------------------------------------------------

def test_supply_reading_follows_vcc_and_catches_a_dip(product_elf, tmp_path):
    """VCC from the 1.1 V bandgap against AVCC (datasheet: ADC = 1.1 V * 1024 / VCC): within one ADC
    step of the set voltage; a 300 ms dip to 4.2 V shows as HEALTH.vcc_min_mv."""
    col, rows, stats, at = run_board(product_elf, tmp_path, 2_200_000, actions=[
        (1_500_000, lambda s: s.set_vcc(4.4)), (1_200_000, lambda s: s.set_vcc(4.2)),
        (300_000, lambda s: s.set_vcc(5.0))])
    h = healths(col)
    assert len(h) >= 4

    def step_mv(v):
        # one ADC step at v volts (v / (1.1 * 1024 / v)), plus 0.2 %: simavr 1.6 scales the ADC by
        # 1023 / V_ref where the datasheet has 1024
        return v * v / (1.1 * 1024) * 1000 + 2.0 * v

    def near(mv, v):
        return abs(mv - 1000 * v) <= step_mv(v) + 1
    assert near(h[0].vcc_mv, 5.0) and h[0].vcc_min_mv == h[0].vcc_mv       # before any change
    assert any(near(x.vcc_mv, 4.4) and near(x.vcc_min_mv, 4.4) for x in h)  # a whole second at 4.4 V
    dips = [x for x in h if x.vcc_min_mv < 4300]
    assert dips and near(dips[0].vcc_min_mv, 4.2)                          # the 300 ms dip
    assert near(h[-1].vcc_mv, 5.0) and near(h[-1].vcc_min_mv, 5.0)         # back


@pytest.mark.parametrize("clear_mcusr", [True, False], ids=["optiboot", "isp"])
def test_watchdog_marker_names_the_reset_even_when_the_bootloader_clears_mcusr(product_elf, tmp_path, clear_mcusr):
    """A main loop hung for 2 s: the watchdog interrupt (0.5 s) writes the marker, the reset follows
    0.5 s later; the rebooted firmware reports bit 4 (and, without optiboot, MCUSR's WDRF). A 0.7 s
    stall is survived: no reset, counted in HEALTH.watchdog_stalls."""
    col, rows, stats, at = run_board(product_elf, tmp_path, 3_000_000, clear_mcusr=clear_mcusr, actions=[
        (1_200_000, lambda s: s.stall(700)), (1_300_000, lambda s: s.stall(2000))])
    assert stats["resets"] == 1 and stats["wdt_interrupts"] == 2
    idents = col.identifies()
    assert len(idents) == 2                              # boot, and the reboot after the watchdog
    st = col.statuses()
    before = [s for s in st if s.reset_cause & C.RESET_WATCHDOG_MARKER == 0]
    after = [s for s in st if s.reset_cause & C.RESET_WATCHDOG_MARKER]
    assert before and after and st.index(after[0]) > st.index(before[-1])
    expected = C.RESET_WATCHDOG_MARKER | (0 if clear_mcusr else C.RESET_WATCHDOG)
    assert all(s.reset_cause == expected for s in after)
    assert all(s.reset_cause & C.RESET_WATCHDOG == 0 for s in before)
    h = healths(col)
    assert any(x.watchdog_stalls == 1 for x in h)        # the 0.7 s stall, survived


def test_set_board_id_guarded_written_read_back_and_kept(product_elf, tmp_path):
    """SET_BOARD_ID: refused while streaming; accepted after STOP; IDENTIFY shows it; the write does
    not block the chips' reads (every conversion clocked out, none overwritten); the EEPROM keeps it
    across a restart (the harness's EEPROM image)."""
    eeprom = tmp_path / "eeprom.bin"
    truth = tmp_path / "truth.csv"
    with SimulatedSensor(realtime=False, elf=product_elf, hold=True, eeprom=eeprom, truth_log=truth) as s:
        col = FrameCollector(s, s.open_serial(timeout_s=0.05))
        col.run_until(500_000)
        assert col.identifies()[0].board_id == C.BOARD_ID_UNSET

        def exchange(wire, code):
            start = len(col.frames)
            col.ser.write(wire)
            return col.wait_for(lambda f: isinstance(f, ReplyFrame) and f.code == code, start_index=start)[1]
        assert exchange(encode_set_board_id(0x2A, 9), CommandCode.SET_BOARD_ID).result == 1   # streaming
        exchange(encode_command(CommandCode.STOP, 1), CommandCode.STOP)
        bad = encode_set_board_id(0x2A, 10, check=0x2A)                                        # bad guard
        col.ser.write(bad)
        assert exchange(encode_set_board_id(0xFFFFFFFF, 11), CommandCode.SET_BOARD_ID).result == 2
        t0 = s.sim_time_us()
        r = exchange(encode_set_board_id(0x2A, 12), CommandCode.SET_BOARD_ID)
        assert r.result == 0 and r.token == 12
        start = len(col.frames)
        col.ser.write(encode_command(CommandCode.IDENTIFY, 13))
        _, ident = col.wait_for(lambda f: isinstance(f, IdentifyFrame), start_index=start)
        assert ident.board_id == 0x2A
        col.run_until(t0 + 1_200_000)
        st = col.statuses()[-1]
        assert st.malformed_commands == 1                # the bad guard, counted, not answered
        s.pause()
        chips = s.stats()["chips"]
    assert all(c["overwritten"] == 0 and c["straddled_reads"] == 0 for c in chips)
    rows = read_truth(truth)
    assert all(r["clocked_out"] for r in rows if t0 < r["ready_us"] < t0 + 1_000_000)
    with SimulatedSensor(realtime=False, elf=product_elf, hold=True, eeprom=eeprom) as s:
        col = FrameCollector(s, s.open_serial(timeout_s=0.05))
        col.run_until(300_000)
        assert col.identifies()[0].board_id == 0x2A      # kept across the "power cycle"


# --- the messages in the three commands ---------------------------------------------------------

FAULTS = {
    "rate_10sps": ({"rates_hz": (10.8, 93.4)}, 0, ChipCondition.RATE_10SPS),
    "dout_stuck_low": ({"faults": {1: "dout_low"}}, 1, ChipCondition.DOUT_STUCK_LOW),
    "dout_stuck_high": ({"faults": {0: "dout_high"}}, 0, ChipCondition.NO_DATA),
    "unpowered": ({"faults": {1: "unpowered"}}, 1, ChipCondition.DOUT_STUCK_LOW),
    "unplugged": ({"faults": {0: "unplugged"}}, 0, ChipCondition.NO_DATA),
}


def headline(chip, cond):
    """The message's first clause: what `alfs.protocol.health` calls it."""
    return describe_chip_condition(chip, cond).split(":")[1].strip()


@pytest.mark.parametrize("name", list(FAULTS))
def test_alfs_stream_shows_the_named_message(product_elf, name, capsys):
    from alfs.cli import main as alfs_main
    kw, chip, cond = FAULTS[name]
    with SimulatedSensor(elf=product_elf, **kw) as sim:      # real time, as a person streams
        rc = alfs_main(["stream", "--port", sim.port, "--duration-s", "1.5", "--plain"])
    out = capsys.readouterr().out
    assert rc == 0, out
    summary = out[out.index("Session summary"):]
    assert f"{['tangential', 'radial'][chip]} channel (HX711 #{chip}): {headline(chip, cond)}" in summary, summary


@pytest.mark.parametrize("name", list(FAULTS))
def test_alfs_check_sensor_names_the_fault(name):
    kw, chip, cond = FAULTS[name]
    # real time: the host's DeviceClock fit is not meant for a device clock 10x faster than its own
    args = [sys.executable, "-m", "alfs", "check-sensor", "--sim"]
    for c, kind in kw.get("faults", {}).items():
        args += ["--sim-fault", f"{c}:{kind}"]
    if "rates_hz" in kw:
        args += ["--sim-rates-hz", *map(str, kw["rates_hz"])]
    p = subprocess.run(args, capture_output=True, text=True, timeout=120)
    assert p.returncode == EXIT_CHECK_FAILED == 4, p.stdout + p.stderr   # not 1: that is a bug (docs/cli.md)
    assert headline(chip, cond) in p.stdout and "FAULT" in p.stdout, p.stdout
    assert "problem(s) found" in p.stdout


def test_alfs_check_sensor_passes_a_good_board():
    p = subprocess.run([sys.executable, "-m", "alfs", "check-sensor", "--sim"],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stdout + p.stderr
    assert p.stdout.count(": OK") >= 4 and "check-sensor: OK" in p.stdout
    # 2 press steps, where wiring.md section 6 has 4: said, so a builder is not left wondering (finding 23)
    assert "press test: 2 steps, not the 4 of a real ALFS: the simulated board models one cell per axis" in p.stdout
    assert p.stdout.count("step 1/2 ") == 1 and p.stdout.count("step 2/2 ") == 1


@pytest.mark.parametrize("name", list(FAULTS))
def test_alfs_calibrate_stops_with_the_named_message(product_elf, name, tmp_path):
    from alfs.calibration.calibrate import run_calibration
    from alfs.calibration.errors import ChannelDeadError
    from alfs.calibration.operator import ScriptedOperator
    from alfs.calibration.protocol import PROTOCOL_DIR, load_protocol
    from alfs.calibration.source import LinkReadingSource
    kw, chip, cond = FAULTS[name]
    protocol = load_protocol(PROTOCOL_DIR / "quick_sim.toml")
    with SimulatedSensor(elf=product_elf, hold=True, **kw) as sim, SensorLink(sim.port) as link:   # real time
        sim.release()
        with pytest.raises(ChannelDeadError) as info:
            run_calibration(LinkReadingSource(link), protocol, ScriptedOperator(), sensor_id="sim",
                            record_path=tmp_path / "rec.json")
    assert headline(chip, cond) in str(info.value), str(info.value)
    assert not (tmp_path / "rec.json").exists()


def test_check_sensor_press_each_cell_with_a_person_at_the_terminal(product_elf):
    """`alfs check-sensor --port P` as a person runs it (stdin a terminal): at each step the test
    plays the person, loading the simulated cell through the harness and pressing Enter. Cells 1
    and 2 of the tangential pair pushed the right way pass; radial cell 1 pushed the wrong way is
    named "the wrong way"; radial cell 2 left alone is named "nothing moved"."""
    import os
    import pty
    import time as _time
    loads = [(60.0, 0.0), (60.0, 0.0), (0.0, -60.0), None]
    master, slave = pty.openpty()
    with SimulatedSensor(elf=product_elf) as sim:          # real time: a person's pace
        p = subprocess.Popen([sys.executable, "-m", "alfs", "check-sensor", "--port", sim.port],
                             stdin=slave, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        lines = []
        try:
            step = 0
            for line in p.stdout:
                lines.append(line.rstrip())
                if "press and hold the cell" in line:
                    if loads[step] is not None:
                        sim.set_force(*loads[step])
                    _time.sleep(0.4)
                    os.write(master, b"\n")
                    step += 1
                elif line.strip() == "release it":
                    sim.set_force(0.0, 0.0)
            p.wait(timeout=60)
        finally:
            if p.poll() is None:
                p.kill()
                p.wait()
            os.close(master)
            os.close(slave)
    text = "\n".join(lines)
    assert p.returncode == EXIT_CHECK_FAILED, text + p.stderr.read()
    verdicts = [ln.strip() for ln in lines if ln.strip().startswith(("OK:", "FAIL:"))]
    assert len(verdicts) == 4, text
    assert verdicts[0].startswith("OK: tangential pair, cell 1: OK, the tangential chip (HX711 #0) moved +")
    assert verdicts[1].startswith("OK: tangential pair, cell 2")
    assert verdicts[2].startswith("FAIL: radial pair, cell 1") and "the wrong way" in verdicts[2]
    assert verdicts[3].startswith("FAIL: radial pair, cell 2") and "nothing moved" in verdicts[3]
    assert any(ln.strip().startswith("live: tangential") for ln in lines)
