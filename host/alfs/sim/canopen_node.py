"""The simulated CANopen stimulator node of the ALFS profile (docs/stimulator_canopen.md).

Three layers, each usable alone:

- `StimNodeLogic`: the node's behaviour as a pure state machine. Every method takes the node's time
  `t_s` and transmits through an injected `NodeTx`; no clock, no bus, no thread. It reads its timing
  and limits from the object dictionary (the profile's EDS), not from the host driver's constants.
- `SimulatedCanopenNode`: that logic inside a `canopen.LocalNode` (object dictionary and SDO server
  from the EDS, RPDO decoding and TPDO encoding by canopen's PDO maps from the EDS mapping) on a
  python-can bus (in process: the ``virtual`` interface), a timer thread that wakes at each
  deadline (heartbeat, consumer, SYNC and setpoint timeouts), a JSON-lines log of
  every received setpoint, every output change and every fault with its node time, and fault knobs.
- `main` / `NodeProcess`: the node in its own process behind a simulated slcan adapter on a pty
  (`alfs.sim.slcan_adapter`), with a Unix control socket (mode 0600) for the fault knobs:
  ``python -m alfs.sim.canopen_node --node 5`` prints the pty to open with python-can's ``slcan``.
  Knobs: EMCY, heartbeat off, SDO error replies, silence, reply delay (`SimulatedCanopenNode.set_reply_delay`),
  corrupt bytes to the host (`SlcanPtyAdapter.set_corruption`), node bus-off, adapter bus-off, vanish.

Safety behaviour (what a real node must do, and what the tests check): pulses only on SYNC and only
with a fresh setpoint (alive counter changed since the previous SYNC); all channels zero and a
latched fault when the host's heartbeat (0x1016) or, while enabled, SYNC (0x2201) or a setpoint
(RPDO event timer) is missing for 100 ms; an out-of-range setpoint latches a fault (EMCY 0xFF01)
and the output stage never exceeds the device limits (0x2200); EMCY on every fault.
"""
from __future__ import annotations

import argparse
import enum
import json
import logging
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Protocol

import can

from alfs.stim import canopen_profile as P

log = logging.getLogger(__name__)

# SDO abort codes (CiA 301 table 22)
ABORT_UNSUPPORTED_ACCESS = 0x06010000
ABORT_VALUE_RANGE = 0x06090030
ABORT_VALUE_TOO_HIGH = 0x06090031
ABORT_VALUE_TOO_LOW = 0x06090032
ABORT_CANNOT_STORE = 0x08000020
ABORT_DEVICE_STATE = 0x08000022


class SdoAbort(Exception):
    """The logic refuses an SDO access; `code` is the CiA 301 abort code."""

    def __init__(self, code: int, reason: str) -> None:
        super().__init__(f"0x{code:08X}: {reason}")
        self.code = code
        self.reason = reason


class StimState(enum.Enum):
    DISABLED = "disabled"
    ENABLED = "enabled"
    FAULT = "fault"


class NodeTx(Protocol):
    """Where the logic's frames go (the runtime encodes them; tests record them)."""

    def heartbeat(self, nmt_state: int) -> None: ...
    def emcy(self, payload: bytes) -> None: ...
    def tpdos(self, statusword: int, fault_code: int, applied_alive: list[int],
              currents_raw: list[int], pulse_widths_raw: list[int]) -> None: ...


COMMUNICATION_FAULTS = {P.FaultCode.HOST_HEARTBEAT_LOST, P.FaultCode.SYNC_LOST, P.FaultCode.SETPOINT_TIMEOUT,
                        P.FaultCode.PDO_LENGTH, P.FaultCode.BUS_OFF}


@dataclass
class _Pair:
    """The latest setpoint received in one RPDO (two channels) and what was used at the last SYNC."""

    counter: int | None = None
    raw: tuple[tuple[int, int], tuple[int, int]] = ((0, 0), (0, 0))
    t_rx: float = 0.0
    monitored: bool = False          # received since OPERATIONAL: deadline monitoring runs
    applied_counter: int | None = None


@dataclass
class _Config:
    cycle_period_us: int
    consumer_raw: int                # 0x1016sub1
    producer_ms: int                 # 0x1017


class StimNodeLogic:
    """The profile node's behaviour; all times are node seconds (monotonic).

    Parameters
    ----------
    node_id : int
        1-127.
    od : canopen.ObjectDictionary
        The profile's object dictionary (defaults give timing and limits).
    tx : NodeTx
        Transmit side.
    log_event : callable, optional
        Receives one dict per event (``{"t": node s, "ev": name, ...}``).
    """

    def __init__(self, node_id: int, od, tx: NodeTx, log_event: Callable[[dict], None] | None = None) -> None:
        self.node_id = node_id
        self.od = od
        self.tx = tx
        self._log = log_event or (lambda event: None)
        lim = od[P.IDX_DEVICE_LIMITS]
        self.n_channels = lim[1].default
        self.max_current_raw = int(round(lim[2].default * lim[2].factor / P.CURRENT_LSB_MA))
        self.min_pw_us = lim[3].default
        self.max_pw_us = lim[4].default
        self.current_factor = od[P.IDX_CURRENT_SETPOINT][1].factor      # mA per raw unit (EDS Factor)
        self.pw_factor = od[P.IDX_PULSE_WIDTH_SETPOINT][1].factor       # us per raw unit
        self.sync_timeout_s = od[P.IDX_SYNC_TIMEOUT].default / 1000.0
        self.rpdo_deadline_s = [od[P.IDX_RPDO_COMM + k][5].default / 1000.0 for k in range(P.N_RPDO)]
        self.consumer_limits = (od[P.IDX_CONSUMER_HEARTBEAT][1].min, od[P.IDX_CONSUMER_HEARTBEAT][1].max)
        self.cycle_limits = (od[P.IDX_CYCLE_PERIOD].min, od[P.IDX_CYCLE_PERIOD].max)
        self.producer_limits = (od[P.IDX_PRODUCER_HEARTBEAT].min, od[P.IDX_PRODUCER_HEARTBEAT].max)
        # knobs
        self.heartbeat_enabled = True
        self.bus_off = False
        self.sdo_errors = False
        self._reset_all()
        self.nmt_state = P.NMT_STATE_BOOTUP

    # -- state ------------------------------------------------------------------------------------
    def _reset_communication(self) -> None:
        self.config = _Config(self.od[P.IDX_CYCLE_PERIOD].default, self.od[P.IDX_CONSUMER_HEARTBEAT][1].default,
                              self.od[P.IDX_PRODUCER_HEARTBEAT].default)
        self.host_hb_active = False
        self.t_host_hb = 0.0
        self.sync_active = False
        self.t_sync = 0.0
        self.next_heartbeat_s: float | None = None

    def _reset_application(self) -> None:
        self.state = StimState.DISABLED
        self.fault_code = P.FaultCode.NONE
        self.error_register = 0
        self.error_history: list[int] = []
        self.controlword = 0
        self.pairs = [_Pair() for _ in range(P.N_RPDO)]
        self.currents_raw = [0] * P.N_CHANNELS
        self.pws_raw = [0] * P.N_CHANNELS
        self.stale_at_last_sync = False
        self.sync_count = 0

    def _reset_all(self) -> None:
        self._reset_application()
        self._reset_communication()

    @property
    def consumer_id(self) -> int:
        return (self.config.consumer_raw >> 16) & 0xFF

    @property
    def consumer_s(self) -> float:
        return (self.config.consumer_raw & 0xFFFF) / 1000.0

    def statusword(self) -> int:
        sw = 0
        if self.state is StimState.ENABLED:
            sw |= P.Status.ENABLED
        if self.state is StimState.FAULT:
            sw |= P.Status.FAULT
        if any(self.currents_raw):
            sw |= P.Status.STIMULATING
        if self.host_hb_active:
            sw |= P.Status.HOST_HEARTBEAT_OK
        if self.sync_active:
            sw |= P.Status.SYNC_OK
        if self.stale_at_last_sync:
            sw |= P.Status.STALE_SETPOINT
        return int(sw)

    def outputs_ma(self) -> tuple[list[float], list[float]]:
        """Output stage in physical units: (currents_ma, pulse_widths_us) per channel."""
        return ([round(r * self.current_factor, 6) for r in self.currents_raw],
                [round(r * self.pw_factor, 6) for r in self.pws_raw])

    def _event(self, t_s: float, ev: str, **fields) -> None:
        self._log({"t": t_s, "ev": ev, **fields})

    def _set_outputs(self, t_s: float, currents: list[int], pws: list[int], reason: str) -> None:
        if currents == self.currents_raw and pws == self.pws_raw:
            return
        self.currents_raw, self.pws_raw = list(currents), list(pws)
        cur, pw = self.outputs_ma()
        self._event(t_s, "output", currents_ma=cur, pulse_widths_us=pw, reason=reason)

    def _zero(self, t_s: float, reason: str) -> None:
        self._set_outputs(t_s, [0] * P.N_CHANNELS, [0] * P.N_CHANNELS, reason)

    def output_stage(self, current_raw: int, pw_raw: int) -> tuple[int, int]:
        """The pulse the output stage delivers for a setpoint: never above the device limits.

        Validation rejects out-of-range setpoints before they get here; this clamp is the last line
        (a hardware team implements it in the pulse generator, independently of the validation).
        """
        current_raw = max(0, min(current_raw, self.max_current_raw))
        if current_raw == 0:
            return 0, 0
        pw_us = min(max(pw_raw * self.pw_factor, self.min_pw_us), self.max_pw_us)
        return current_raw, int(pw_us // self.pw_factor)

    # -- NMT ----------------------------------------------------------------------------------------
    def boot(self, t_s: float) -> None:
        """Power-on or reset node: defaults, boot-up message, PRE-OPERATIONAL, heartbeat starts."""
        self._reset_all()
        self._zero(t_s, "boot")
        self._bootup(t_s)

    def _bootup(self, t_s: float) -> None:
        self.nmt_state = P.NMT_STATE_BOOTUP
        self._send_heartbeat(P.NMT_STATE_BOOTUP)
        self.nmt_state = P.NMT_STATE_PRE_OPERATIONAL
        self.next_heartbeat_s = t_s + self.config.producer_ms / 1000.0
        self._event(t_s, "nmt", state=P.NMT_STATE_NAMES[self.nmt_state], cause="boot-up")

    def on_nmt(self, command: int, target: int, t_s: float) -> None:
        if target not in (0, self.node_id):
            return
        if command == P.NMT_START:
            if self.nmt_state != P.NMT_STATE_OPERATIONAL:
                for pair in self.pairs:
                    pair.monitored = False
                    pair.applied_counter = pair.counter
                self.sync_active = False
                self.nmt_state = P.NMT_STATE_OPERATIONAL
        elif command == P.NMT_STOP:
            self._leave_operational(t_s, "NMT stop")
            self.nmt_state = P.NMT_STATE_STOPPED
        elif command == P.NMT_ENTER_PRE_OPERATIONAL:
            self._leave_operational(t_s, "NMT enter pre-operational")
            self.nmt_state = P.NMT_STATE_PRE_OPERATIONAL
        elif command == P.NMT_RESET_NODE:
            self._event(t_s, "nmt", state="RESET NODE", cause="NMT")
            self.boot(t_s)
            return
        elif command == P.NMT_RESET_COMMUNICATION:
            self._leave_operational(t_s, "NMT reset communication")
            self._reset_communication()
            self._event(t_s, "nmt", state="RESET COMMUNICATION", cause="NMT")
            self._bootup(t_s)
            return
        else:
            return
        self._event(t_s, "nmt", state=P.NMT_STATE_NAMES[self.nmt_state], cause=f"command 0x{command:02X}")

    def _leave_operational(self, t_s: float, reason: str) -> None:
        if self.state is StimState.ENABLED:
            self.state = StimState.DISABLED
            self._event(t_s, "state", state=self.state.value, cause=reason)
        self._zero(t_s, reason)
        self.sync_active = False

    # -- heartbeat ----------------------------------------------------------------------------------
    def on_host_heartbeat(self, producer_id: int, nmt_state: int, t_s: float) -> None:
        if producer_id != self.consumer_id:
            return
        self.t_host_hb = t_s
        self.host_hb_active = True
        self._event(t_s, "host_hb", state=nmt_state)

    def _send_heartbeat(self, state: int) -> None:
        if self.heartbeat_enabled and not self.bus_off:
            self.tx.heartbeat(state)

    # -- SYNC: the only moment a pulse happens ------------------------------------------------------
    def on_sync(self, t_s: float, dlc: int = 0) -> None:
        if self.nmt_state != P.NMT_STATE_OPERATIONAL or self.bus_off:
            return
        self.sync_count += 1
        self.t_sync = t_s
        self.sync_active = True
        currents = [0] * P.N_CHANNELS
        pws = [0] * P.N_CHANNELS
        stale = False
        if self.state is StimState.ENABLED:
            for k, pair in enumerate(self.pairs):
                if pair.counter is None:
                    continue
                if pair.counter == pair.applied_counter:
                    stale = stale or pair.monitored
                    continue
                pair.applied_counter = pair.counter
                for j, (i_raw, pw_raw) in enumerate(pair.raw):
                    ch = 2 * k + j
                    currents[ch], pws[ch] = self.output_stage(i_raw, pw_raw)
        self.stale_at_last_sync = stale
        self._set_outputs(t_s, currents, pws, "sync")
        self._event(t_s, "sync", n=self.sync_count, stale=stale, pulsed_ma=self.outputs_ma()[0])
        self.tx.tpdos(self.statusword(), int(self.fault_code),
                      [p.applied_counter or 0 for p in self.pairs], list(self.currents_raw), list(self.pws_raw))

    # -- setpoints ----------------------------------------------------------------------------------
    def on_rpdo(self, pdo: int, counter: int, raw: tuple[tuple[int, int], tuple[int, int]], t_s: float) -> None:
        """RPDO `pdo` (1-4) decoded: alive `counter` and ((current_raw, pw_raw), (current_raw, pw_raw))."""
        if self.nmt_state != P.NMT_STATE_OPERATIONAL or self.bus_off:
            return
        chans = P.channels_of_rpdo(pdo)
        self._event(t_s, "rx_setpoint", pdo=pdo, counter=counter,
                    channels=[[ch, round(i * self.current_factor, 6), round(pw * self.pw_factor, 6), i, pw]
                              for ch, (i, pw) in zip(chans, raw)])
        for ch, (i_raw, pw_raw) in zip(chans, raw):
            pw_us = pw_raw * self.pw_factor
            if i_raw > self.max_current_raw or (i_raw > 0 and not self.min_pw_us <= pw_us <= self.max_pw_us):
                detail = bytes([ch, min(i_raw // 10, 255), min(pw_raw, 255)])
                self.fault(P.FaultCode.SETPOINT_OUT_OF_RANGE, t_s, detail=detail,
                           note=f"channel {ch}: {i_raw * self.current_factor:.1f} mA, {pw_us:.0f} us")
                return
        pair = self.pairs[pdo - 1]
        pair.counter, pair.raw, pair.t_rx, pair.monitored = counter, raw, t_s, True

    def on_rpdo_length_error(self, pdo: int, length: int, t_s: float) -> None:
        if self.nmt_state != P.NMT_STATE_OPERATIONAL or self.bus_off:
            return
        self.fault(P.FaultCode.PDO_LENGTH, t_s, detail=bytes([pdo, length]),
                   note=f"RPDO{pdo} with {length} bytes")

    # -- faults -------------------------------------------------------------------------------------
    def fault(self, code: P.FaultCode, t_s: float, *, detail: bytes = b"", due_s: float | None = None,
              note: str = "", emcy_code: int | None = None) -> None:
        """Zero all channels at once, latch FAULT (first cause kept), record, EMCY."""
        info = P.FAULTS[code]
        emcy_code = info.emcy_code if emcy_code is None else emcy_code
        self._zero(t_s, f"fault {code.name}")
        if self.state is not StimState.FAULT:
            self.state = StimState.FAULT
            self.fault_code = code
            self._event(t_s, "state", state=self.state.value, cause=code.name)
        self.error_register |= info.error_register
        self.error_history.insert(0, (int(code) << 16) | emcy_code)
        del self.error_history[8:]
        self._event(t_s, "fault", code=int(code), name=code.name, emcy=emcy_code, note=note,
                    **({"due": due_s} if due_s is not None else {}))
        if self.nmt_state in (P.NMT_STATE_OPERATIONAL, P.NMT_STATE_PRE_OPERATIONAL) and not self.bus_off:
            payload = P.emcy_payload(emcy_code, self.error_register, int(code), detail)
            self.tx.emcy(payload)
            self._event(t_s, "emcy", code=emcy_code, register=self.error_register, data=payload[3:].hex())
        if code in COMMUNICATION_FAULTS and self.nmt_state == P.NMT_STATE_OPERATIONAL:
            # 0x1029sub1 = 0: a communication error sends an operational node to PRE-OPERATIONAL
            self.nmt_state = P.NMT_STATE_PRE_OPERATIONAL
            self.sync_active = False
            self._event(t_s, "nmt", state=P.NMT_STATE_NAMES[self.nmt_state], cause="error behaviour (0x1029)")

    def set_bus_off(self, on: bool, t_s: float) -> None:
        """The node's CAN controller leaves (on) or rejoins (off) the bus."""
        if on and not self.bus_off:
            self._zero(t_s, "fault BUS_OFF")
            if self.state is not StimState.FAULT:
                self.state = StimState.FAULT
                self.fault_code = P.FaultCode.BUS_OFF
                self._event(t_s, "state", state=self.state.value, cause="BUS_OFF")
            self.bus_off = True
            self.host_hb_active = False
            self.sync_active = False
            self._event(t_s, "fault", code=int(P.FaultCode.BUS_OFF), name="BUS_OFF", emcy=None,
                        note="CAN controller bus-off: no frame sent or received")
        elif not on and self.bus_off:
            self.bus_off = False
            # on recovery the node reports the bus-off by EMCY 0x8140 and goes PRE-OPERATIONAL
            self.fault(P.FaultCode.BUS_OFF, t_s, note="recovered from bus-off")

    # -- timer --------------------------------------------------------------------------------------
    def tick(self, t_s: float) -> None:
        """Deadline checks and heartbeat production; call at least every millisecond."""
        if self.host_hb_active and t_s - self.t_host_hb > self.consumer_s:
            self.host_hb_active = False
            self.fault(P.FaultCode.HOST_HEARTBEAT_LOST, t_s, due_s=self.t_host_hb + self.consumer_s,
                       note=f"last host heartbeat at {self.t_host_hb:.6f}")
        if (self.sync_active and self.state is StimState.ENABLED
                and t_s - self.t_sync > self.sync_timeout_s):
            self.sync_active = False
            self.fault(P.FaultCode.SYNC_LOST, t_s, due_s=self.t_sync + self.sync_timeout_s,
                       note=f"last SYNC at {self.t_sync:.6f}")
        if self.state is StimState.ENABLED:
            for k, pair in enumerate(self.pairs):
                if pair.monitored and t_s - pair.t_rx > self.rpdo_deadline_s[k]:
                    pair.monitored = False
                    self.fault(P.FaultCode.SETPOINT_TIMEOUT, t_s, due_s=pair.t_rx + self.rpdo_deadline_s[k],
                               detail=bytes([k + 1]), note=f"RPDO{k + 1} last received at {pair.t_rx:.6f}")
        if self.next_heartbeat_s is not None and t_s >= self.next_heartbeat_s - 1e-9:   # 1 ns: float sums
            self._send_heartbeat(self.nmt_state)
            period = self.config.producer_ms / 1000.0
            self.next_heartbeat_s += period
            if self.next_heartbeat_s <= t_s:
                self.next_heartbeat_s = t_s + period

    def next_deadline(self) -> float | None:
        """The earliest node time at which `tick` has something to do (None: nothing scheduled)."""
        times = []
        if self.next_heartbeat_s is not None:
            times.append(self.next_heartbeat_s)
        if self.host_hb_active:
            times.append(self.t_host_hb + self.consumer_s)
        if self.state is StimState.ENABLED:
            if self.sync_active:
                times.append(self.t_sync + self.sync_timeout_s)
            times += [p.t_rx + d for p, d in zip(self.pairs, self.rpdo_deadline_s) if p.monitored]
        return min(times) if times else None

    # -- SDO ----------------------------------------------------------------------------------------
    def sdo_read(self, index: int, subindex: int) -> int | None:
        """Live value of an object, None to let the object dictionary answer."""
        if self.sdo_errors:
            raise SdoAbort(ABORT_DEVICE_STATE, "error replies knob")
        if index == P.IDX_ERROR_REGISTER:
            return self.error_register
        if index == P.IDX_ERROR_HISTORY:
            if subindex == 0:
                return len(self.error_history)
            return self.error_history[subindex - 1] if subindex <= len(self.error_history) else 0
        if index == P.IDX_CYCLE_PERIOD:
            return self.config.cycle_period_us
        if index == P.IDX_CONSUMER_HEARTBEAT and subindex == 1:
            return self.config.consumer_raw
        if index == P.IDX_PRODUCER_HEARTBEAT:
            return self.config.producer_ms
        if index == P.IDX_CONTROLWORD:
            return self.controlword
        if index == P.IDX_STATUSWORD:
            return self.statusword()
        if index == P.IDX_FAULT_CODE:
            return int(self.fault_code)
        if subindex >= 1:
            if index == P.IDX_ALIVE and subindex <= P.N_RPDO:
                return self.pairs[subindex - 1].counter or 0
            if index in (P.IDX_CURRENT_SETPOINT, P.IDX_PULSE_WIDTH_SETPOINT) and subindex <= P.N_CHANNELS:
                pair = self.pairs[P.rpdo_of_channel(subindex) - 1]
                i_raw, pw_raw = pair.raw[(subindex - 1) % 2]
                return i_raw if index == P.IDX_CURRENT_SETPOINT else pw_raw
            if index == P.IDX_APPLIED_ALIVE and subindex <= P.N_RPDO:
                return self.pairs[subindex - 1].applied_counter or 0
            if index == P.IDX_APPLIED_CURRENT and subindex <= P.N_CHANNELS:
                return self.currents_raw[subindex - 1]
            if index == P.IDX_APPLIED_PULSE_WIDTH and subindex <= P.N_CHANNELS:
                return self.pws_raw[subindex - 1]
        return None

    def sdo_write(self, index: int, subindex: int, value: int, t_s: float) -> None:
        """Validate and apply an SDO download; `SdoAbort` refuses it."""
        if self.sdo_errors:
            raise SdoAbort(ABORT_DEVICE_STATE, "error replies knob")
        self._event(t_s, "sdo_write", index=index, sub=subindex, value=value)
        if index == P.IDX_CONTROLWORD:
            self._controlword(value, t_s)
        elif index == P.IDX_CYCLE_PERIOD:
            self._check_range(value, self.cycle_limits, "communication cycle period")
            self.config.cycle_period_us = value
        elif index == P.IDX_CONSUMER_HEARTBEAT and subindex == 1:
            self._check_range(value, self.consumer_limits, "consumer heartbeat (producer 0x7F, 20-100 ms)")
            self.config.consumer_raw = value
        elif index == P.IDX_PRODUCER_HEARTBEAT:
            self._check_range(value, self.producer_limits, "producer heartbeat time")
            self.config.producer_ms = value
        elif index == P.IDX_ERROR_HISTORY and subindex == 0:
            if value != 0:
                raise SdoAbort(ABORT_VALUE_RANGE, "only 0 (clear) may be written to 0x1003sub0")
            self.error_history.clear()
        elif index in (P.IDX_ALIVE, P.IDX_CURRENT_SETPOINT, P.IDX_PULSE_WIDTH_SETPOINT):
            raise SdoAbort(ABORT_CANNOT_STORE, "setpoints are accepted only through the RPDOs")

    @staticmethod
    def _check_range(value: int, limits: tuple[int | None, int | None], what: str) -> None:
        low, high = limits
        if low is not None and value < low:
            raise SdoAbort(ABORT_VALUE_TOO_LOW, f"{what}: {value} below {low}")
        if high is not None and value > high:
            raise SdoAbort(ABORT_VALUE_TOO_HIGH, f"{what}: {value} above {high}")

    def _controlword(self, value: int, t_s: float) -> None:
        if value & ~P.CONTROL_VALID_BITS:
            raise SdoAbort(ABORT_VALUE_RANGE, f"controlword 0x{value:04X}: reserved bits set")
        rising_reset = bool(value & P.Control.FAULT_RESET) and not self.controlword & P.Control.FAULT_RESET
        if rising_reset and self.state is StimState.FAULT:
            if self.bus_off:
                raise SdoAbort(ABORT_DEVICE_STATE, "fault reset refused: bus-off")
            self.state = StimState.DISABLED
            self.fault_code = P.FaultCode.NONE
            self.error_register = 0
            self._event(t_s, "state", state=self.state.value, cause="fault reset")
            if self.nmt_state in (P.NMT_STATE_OPERATIONAL, P.NMT_STATE_PRE_OPERATIONAL):
                self.tx.emcy(P.emcy_payload(P.EMCY_ERROR_RESET, 0, 0))
                self._event(t_s, "emcy", code=P.EMCY_ERROR_RESET, register=0, data="")
        if value & P.Control.ENABLE:
            if self.state is StimState.FAULT:
                raise SdoAbort(ABORT_DEVICE_STATE, f"enable refused: fault {self.fault_code.name} latched")
            if self.nmt_state != P.NMT_STATE_OPERATIONAL:
                raise SdoAbort(ABORT_DEVICE_STATE, "enable refused: not OPERATIONAL")
            if not (self.host_hb_active and t_s - self.t_host_hb <= self.consumer_s):
                raise SdoAbort(ABORT_DEVICE_STATE, "enable refused: no host heartbeat")
            if self.state is not StimState.ENABLED:
                self.state = StimState.ENABLED
                for pair in self.pairs:
                    pair.applied_counter = pair.counter   # a setpoint from before enable is not fresh
                self._event(t_s, "state", state=self.state.value, cause="controlword enable")
        elif self.state is StimState.ENABLED:
            self.state = StimState.DISABLED
            self._zero(t_s, "controlword disable")
            self._event(t_s, "state", state=self.state.value, cause="controlword disable")
        self.controlword = value

    def snapshot(self) -> dict:
        cur, pw = self.outputs_ma()
        return {"nmt": P.NMT_STATE_NAMES.get(self.nmt_state, str(self.nmt_state)), "state": self.state.value,
                "fault_code": int(self.fault_code), "fault": self.fault_code.name, "statusword": self.statusword(),
                "currents_ma": cur, "pulse_widths_us": pw, "sync_count": self.sync_count,
                "heartbeat": self.heartbeat_enabled, "bus_off": self.bus_off, "sdo_errors": self.sdo_errors,
                "cycle_period_us": self.config.cycle_period_us, "consumer_raw": self.config.consumer_raw,
                "producer_ms": self.config.producer_ms}


# ================================================================================================
# runtime: the logic in a canopen LocalNode on a python-can bus
# ================================================================================================
class EventLog:
    """Events in memory (for in-process tests) and as JSON lines in a file (for other processes)."""

    def __init__(self, path: str | Path | None = None, maxlen: int = 200_000) -> None:
        self.events: deque[dict] = deque(maxlen=maxlen)
        self._lock = threading.Lock()
        self.path = Path(path) if path else None
        self._fh = open(self.path, "a", buffering=1, encoding="utf-8") if self.path else None

    def __call__(self, event: dict) -> None:
        with self._lock:
            self.events.append(event)
            if self._fh is not None:
                self._fh.write(json.dumps(event, separators=(",", ":")) + "\n")

    def of(self, ev: str) -> list[dict]:
        with self._lock:
            return [e for e in self.events if e["ev"] == ev]

    def close(self) -> None:
        with self._lock:
            if self._fh is not None:
                self._fh.close()
                self._fh = None


def read_log(path: str | Path) -> list[dict]:
    """The events a node process wrote so far (complete lines only)."""
    events = []
    with open(path, encoding="utf-8") as fh:
        for line in fh:
            if line.endswith("\n"):
                events.append(json.loads(line))
    return events


class LogFollower:
    """Read a node process's JSON-lines log incrementally (new complete lines since the last call)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._offset = 0
        self._partial = b""

    def new(self) -> list[dict]:
        try:
            with open(self.path, "rb") as fh:
                fh.seek(self._offset)
                data = fh.read()
        except FileNotFoundError:
            return []
        self._offset += len(data)
        data = self._partial + data
        lines = data.split(b"\n")
        self._partial = lines.pop()
        return [json.loads(line) for line in lines if line]


class _GatedListener(can.Listener):
    """Feeds frames to the canopen network unless the node is bus-off or NMT STOPPED forbids SDO."""

    def __init__(self, node: "SimulatedCanopenNode") -> None:
        self.node = node

    def on_message_received(self, msg: can.Message) -> None:
        if msg.is_error_frame or msg.is_remote_frame:
            return
        logic = self.node.logic
        if logic.bus_off:
            return
        if msg.arbitration_id == 0x600 + logic.node_id and logic.nmt_state == P.NMT_STATE_STOPPED:
            return                                    # no SDO in STOPPED (CiA 301 7.3.2.2.3)
        try:
            self.node.network.notify(msg.arbitration_id, msg.data, msg.timestamp)
        except Exception:                             # a callback error must not stop the node's reception
            log.exception("simulated node: error handling frame 0x%03X", msg.arbitration_id)

    def stop(self) -> None:
        pass


class _RuntimeTx:
    """NodeTx onto the canopen network: TPDOs encoded by canopen's PDO maps (EDS mapping)."""

    def __init__(self, node: "SimulatedCanopenNode") -> None:
        self.node = node

    def _send(self, cob_id: int, data: bytes) -> None:
        if self.node.silent or self.node.logic.bus_off:
            return
        try:
            self.node.network.send_message(cob_id, data)
        except (can.CanError, RuntimeError) as exc:
            log.warning("simulated node: send 0x%03X failed: %s", cob_id, exc)

    def heartbeat(self, nmt_state: int) -> None:
        self._send(P.cob_heartbeat(self.node.node_id), bytes([nmt_state]))

    def emcy(self, payload: bytes) -> None:
        self._send(P.cob_emcy(self.node.node_id), payload)

    def tpdos(self, statusword, fault_code, applied_alive, currents_raw, pulse_widths_raw) -> None:
        values = {1: [statusword, fault_code, *applied_alive], 2: currents_raw[:4], 3: currents_raw[4:],
                  4: pulse_widths_raw}
        for number, pdo_map in self.node.local.tpdo.map.items():
            for var, value in zip(pdo_map.map, values[number]):
                var.raw = value
            self._send(pdo_map.cob_id, bytes(pdo_map.data))


class _DelayLine:
    """The node's transmit queue for the reply-delay knob: every frame leaves `delay_s` after it was sent.

    A slow node firmware or a congested gateway: heartbeats, TPDOs, SDO answers and EMCY reach the host
    late, in their order (no frame overtakes another, also when the delay changes); what the node
    receives is not delayed. With no delay and nothing queued a frame goes at once, on the caller's thread.
    `may_send` is asked again when a held frame is due (silence or bus-off meanwhile drop it).
    """

    def __init__(self, send: Callable[[int, bytes, bool], None], may_send: Callable[[], bool]) -> None:
        self._send = send
        self._may_send = may_send
        self.delay_s = 0.0
        self.delayed_frames = 0
        self._queue: deque[tuple[float, int, bytes, bool]] = deque()
        self._cond = threading.Condition()
        self._thread: threading.Thread | None = None
        self._closed = False

    def put(self, can_id: int, data: bytes, remote: bool = False) -> None:
        with self._cond:
            if self.delay_s <= 0.0 and not self._queue:
                direct = True
            else:
                direct = False
                self._queue.append((time.monotonic() + self.delay_s, can_id, bytes(data), remote))
                self.delayed_frames += 1
                self._ensure_thread()
                self._cond.notify()
        if direct:
            self._send(can_id, data, remote)

    def _ensure_thread(self) -> None:
        if self._thread is None and not self._closed:
            self._thread = threading.Thread(target=self._run, name="sim-canopen-delay", daemon=True)
            self._thread.start()

    def _next_due(self) -> tuple[int, bytes, bool] | None:
        """Wait for the head frame's time; None when closed."""
        with self._cond:
            while not self._closed:
                if self._queue:
                    wait = self._queue[0][0] - time.monotonic()
                    if wait <= 0:
                        return self._queue.popleft()[1:]
                    self._cond.wait(wait)
                else:
                    self._cond.wait()
            return None

    def _run(self) -> None:
        while (frame := self._next_due()) is not None:
            if not self._may_send():
                continue
            try:
                self._send(*frame)
            except (can.CanError, RuntimeError) as exc:
                log.warning("simulated node: delayed send 0x%03X failed: %s", frame[0], exc)

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._queue.clear()
            self._cond.notify_all()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)


class SimulatedCanopenNode:
    """The profile node on a python-can bus: `start()`, fault knobs, `close()`.

    Parameters
    ----------
    node_id : int
        1-126 (0x7F is the host).
    bus : can.BusABC, optional
        The node's bus (it owns and shuts it down). Default: python-can ``virtual`` on `channel`.
    channel : str
        Virtual bus channel name when `bus` is not given (the host uses ``canopen:virtual:node=N:channel=NAME``).
    log_path : path, optional
        Also write the event log there as JSON lines.
    clock : callable
        Node time in seconds (monotonic).
    od : canopen.ObjectDictionary, optional
        Another object dictionary (tests: a node that is not of this profile).
    """

    def __init__(self, node_id: int = 5, *, bus: can.BusABC | None = None, channel: str = "alfs-canopen",
                 log_path: str | Path | None = None, clock: Callable[[], float] = time.monotonic,
                 max_wait_s: float = 0.020, od=None) -> None:
        import canopen

        if not 1 <= node_id <= 126:
            raise ValueError(f"node id {node_id}: expected 1-126 (0x7F is the host)")
        self.node_id = node_id
        self.clock = clock
        self.max_wait_s = max_wait_s
        self.log = EventLog(log_path)
        self.silent = False
        self._lock = threading.RLock()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self.od = od if od is not None else P.load_od(node_id)
        self.local = canopen.LocalNode(node_id, self.od)
        self.logic = StimNodeLogic(node_id, self.od, _RuntimeTx(self), self.log)
        self._bus = bus if bus is not None else can.Bus(interface="virtual", channel=channel,
                                                          receive_own_messages=False)
        self.network = canopen.Network(self._bus)
        self.network.NOTIFIER_CYCLE = 0.05
        self.network.listeners = [_GatedListener(self)]
        self.network[node_id] = self.local
        self.network.unsubscribe(0, self.local.nmt.on_command)        # NMT handled by the logic
        self.local._write_callbacks.remove(self.local.nmt.on_write)    # heartbeat produced by the logic
        self.local.add_read_callback(self._sdo_read)
        self.local.add_write_callback(self._sdo_write)
        self.local.rpdo.read(from_od=True)
        self.local.tpdo.read(from_od=True)
        for number, pdo_map in self.local.rpdo.map.items():
            pdo_map.add_callback(self._on_rpdo_map(number))
        self.network.subscribe(P.COB_SYNC, self._on_sync)
        self.network.subscribe(P.COB_NMT, self._on_nmt)
        self.network.subscribe(P.cob_heartbeat(P.HOST_NODE_ID), self._on_host_heartbeat)
        self._gate_transmissions()
        self._thread = threading.Thread(target=self._run, name=f"sim-canopen-node-{node_id}", daemon=True)

    # -- lifecycle ----------------------------------------------------------------------------------
    def start(self) -> "SimulatedCanopenNode":
        self.network.connect()
        with self._lock:
            self.logic.boot(self.clock())
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        self._wake.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        self._delay.close()
        try:
            self.network.disconnect()
        except Exception:
            log.debug("network disconnect", exc_info=True)
        self.log.close()

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.close()

    def _run(self) -> None:
        """The firmware timer: tick at the next deadline (frames that move deadlines wake it early)."""
        while not self._stop.is_set():
            with self._lock:
                now = self.clock()
                self.logic.tick(now)
                deadline = self.logic.next_deadline()
            wait = self.max_wait_s if deadline is None else min(self.max_wait_s, max(0.0, deadline - now))
            if self._wake.wait(wait):
                self._wake.clear()

    # -- frames in ----------------------------------------------------------------------------------
    def _on_sync(self, can_id, data, timestamp) -> None:
        with self._lock:
            self.logic.on_sync(self.clock(), len(data))

    def _on_nmt(self, can_id, data, timestamp) -> None:
        if len(data) != 2:
            return
        with self._lock:
            self.logic.on_nmt(data[0], data[1], self.clock())
        self._wake.set()

    def _on_host_heartbeat(self, can_id, data, timestamp) -> None:
        if len(data) < 1:
            return
        with self._lock:
            self.logic.on_host_heartbeat(can_id - 0x700, data[0] & 0x7F, self.clock())
        self._wake.set()

    def _on_rpdo_map(self, number: int):
        expected = P.RPDO_STRUCT.size

        def callback(pdo_map) -> None:
            t = self.clock()
            with self._lock:
                if len(pdo_map.data) != expected:
                    self.logic.on_rpdo_length_error(number, len(pdo_map.data), t)
                    return
                counter, ia, pwa, ib, pwb = (var.raw for var in pdo_map.map)   # decoded by the EDS mapping
                self.logic.on_rpdo(number, counter, ((ia, pwa), (ib, pwb)), t)
            self._wake.set()
        return callback

    def _sdo_read(self, index, subindex, od):
        from canopen.sdo import SdoAbortedError
        with self._lock:
            try:
                return self.logic.sdo_read(index, subindex)
            except SdoAbort as exc:
                raise SdoAbortedError(exc.code) from None

    def _sdo_write(self, index, subindex, od, data):
        from canopen.sdo import SdoAbortedError
        with self._lock:
            try:
                self.logic.sdo_write(index, subindex, od.decode_raw(data), self.clock())
            except SdoAbort as exc:
                raise SdoAbortedError(exc.code) from None
        self._wake.set()

    # -- fault knobs --------------------------------------------------------------------------------
    def inject_fault(self, fault: P.FaultCode = P.FaultCode.OUTPUT_STAGE, emcy_code: int | None = None) -> float:
        """The node detects a fault of its own (EMCY knob); returns the node time of the injection."""
        with self._lock:
            t = self.clock()
            self.logic.fault(P.FaultCode(fault), t, emcy_code=emcy_code, note="injected")
        return t

    def set_heartbeat(self, on: bool) -> None:
        with self._lock:
            self.logic.heartbeat_enabled = bool(on)
            self.logic._event(self.clock(), "knob", knob="heartbeat", on=bool(on))

    def set_silence(self, on: bool) -> None:
        """Transmit nothing (heartbeat, TPDOs, SDO answers, EMCY) while still receiving and acting."""
        with self._lock:
            self.silent = bool(on)
            self.logic._event(self.clock(), "knob", knob="silence", on=bool(on))

    def set_error_replies(self, on: bool) -> None:
        """Answer every SDO request with abort 0x08000022."""
        with self._lock:
            self.logic.sdo_errors = bool(on)
            self.logic._event(self.clock(), "knob", knob="error_replies", on=bool(on))

    def set_bus_off(self, on: bool) -> float:
        with self._lock:
            t = self.clock()
            self.logic.set_bus_off(bool(on), t)
        return t

    def set_reply_delay(self, delay_ms: float) -> None:
        """Everything the node transmits (heartbeat, TPDOs, SDO answers, EMCY) reaches the bus `delay_ms`
        late (0: at once again); the node still receives and acts at once."""
        delay_ms = float(delay_ms)
        if not 0.0 <= delay_ms <= 60_000.0:
            raise ValueError(f"delay_ms {delay_ms}: expected 0-60000")
        with self._lock:
            self._delay.delay_s = delay_ms / 1000.0
            self.logic._event(self.clock(), "knob", knob="delay", delay_ms=delay_ms)

    def _may_transmit(self) -> bool:
        return not (self.silent or self.logic.bus_off)

    def _gate_transmissions(self) -> None:
        # canopen's SdoServer answers through network.send_message: silence, bus-off and the reply delay
        # apply to those too
        self._delay = _DelayLine(self.network.send_message, self._may_transmit)

        def gated(can_id, data, remote=False):
            if self._may_transmit():
                self._delay.put(can_id, data, remote)
        self.network.send_message = gated

    def snapshot(self) -> dict:
        with self._lock:
            return self.logic.snapshot() | {"silent": self.silent, "reply_delay_ms": self._delay.delay_s * 1000,
                                            "delayed_frames": self._delay.delayed_frames}


# ================================================================================================
# the node in its own process, behind a simulated slcan adapter on a pty
# ================================================================================================
class ControlServer:
    """Unix stream socket (mode 0600), one JSON object per line in, one JSON line out."""

    def __init__(self, path: str | Path, handler: Callable[[dict], dict]) -> None:
        self.path = Path(path)
        if self.path.exists() or self.path.is_symlink():
            self.path.unlink()
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        old = os.umask(0o177)
        try:
            self._sock.bind(str(self.path))
        finally:
            os.umask(old)
        os.chmod(self.path, 0o600)
        self._sock.listen(4)
        self._handler = handler
        self._thread = threading.Thread(target=self._serve, name="sim-canopen-control", daemon=True)
        self._closed = False

    def start(self) -> "ControlServer":
        self._thread.start()
        return self

    def _serve(self) -> None:
        while not self._closed:
            try:
                conn, _ = self._sock.accept()
            except OSError:
                return
            threading.Thread(target=self._client, args=(conn,), daemon=True).start()

    def _client(self, conn: socket.socket) -> None:
        with conn, conn.makefile("rwb") as fh:
            for line in fh:
                try:
                    reply = self._handler(json.loads(line))
                except Exception as exc:                  # a bad request gets an error reply, not a crash
                    reply = {"ok": False, "error": f"{type(exc).__name__}: {exc}"}
                try:
                    fh.write(json.dumps(reply).encode() + b"\n")
                    fh.flush()
                except OSError:
                    return

    def close(self) -> None:
        self._closed = True
        try:
            self._sock.close()
        finally:
            if self.path.exists():
                self.path.unlink()


def control(path: str | Path, cmd: str, timeout_s: float = 5.0, **args) -> dict:
    """Send one knob command to a node process's control socket and return its reply."""
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as sock:
        sock.settimeout(timeout_s)
        sock.connect(str(path))
        sock.sendall(json.dumps({"cmd": cmd, **args}).encode() + b"\n")
        data = b""
        while not data.endswith(b"\n"):
            chunk = sock.recv(4096)
            if not chunk:
                break
            data += chunk
    if not data:
        raise ConnectionError(f"control socket {path}: no reply to {cmd!r}")
    return json.loads(data)


KNOBS = ("emcy", "heartbeat", "error_replies", "silence", "delay", "corrupt", "bus_off", "adapter_bus_off",
         "vanish", "status")

#: `alfs sim-stimulator canopen` (the command finds simulated stimulators by these three names)
SIM_STIMULATOR_KIND = "canopen"


class NodeProcessRuntime:
    """What runs inside the node process: adapter + node + control socket."""

    def __init__(self, node_id: int, *, log_path: str | Path | None, control_path: str | Path | None,
                 link: str | Path | None = None) -> None:
        channel = f"alfs-sim-canopen-{os.getpid()}-{node_id}"
        from alfs.sim.slcan_adapter import SlcanPtyAdapter

        self.adapter = SlcanPtyAdapter(can.Bus(interface="virtual", channel=channel), link=link)
        self.node = SimulatedCanopenNode(node_id, bus=can.Bus(interface="virtual", channel=channel),
                                         log_path=log_path)
        self.control = ControlServer(control_path, self.handle) if control_path else None
        self.done = threading.Event()

    def start(self) -> "NodeProcessRuntime":
        self.node.start()
        self.adapter.start()
        if self.control is not None:
            self.control.start()
        return self

    def handle(self, req: dict) -> dict:
        cmd = req.get("cmd")
        on = bool(req.get("on", True))
        if cmd == "emcy":
            fault = req.get("fault", int(P.FaultCode.OUTPUT_STAGE))
            fault = P.FaultCode[fault.upper()] if isinstance(fault, str) else P.FaultCode(int(fault))
            t = self.node.inject_fault(fault, req.get("emcy_code"))
            return {"ok": True, "t": t}
        if cmd == "heartbeat":
            self.node.set_heartbeat(on)
        elif cmd == "error_replies":
            self.node.set_error_replies(on)
        elif cmd == "silence":
            self.node.set_silence(on)
        elif cmd == "delay":
            self.node.set_reply_delay(req.get("delay_ms", 0) if on else 0)
        elif cmd == "corrupt":
            return self._corrupt(req, on)
        elif cmd == "bus_off":
            return {"ok": True, "t": self.node.set_bus_off(on)}
        elif cmd == "adapter_bus_off":
            self.adapter.set_bus_off(on)
        elif cmd == "vanish":
            t = self.node.clock()
            self.adapter.vanish()
            self.node.log({"t": t, "ev": "knob", "knob": "vanish", "on": True})
            threading.Timer(0.2, self.done.set).start()
            return {"ok": True, "t": t}
        elif cmd == "status":
            return {"ok": True, "status": self.node.snapshot(), "adapter_commands": len(self.adapter.protocol.commands_seen),
                    "adapter_corrupted_bytes": self.adapter.corrupted_bytes}
        else:
            return {"ok": False, "error": f"unknown command {cmd!r}, expected one of {', '.join(KNOBS)}"}
        return {"ok": True, "t": self.node.clock()}

    def _corrupt(self, req: dict, on: bool) -> dict:
        """The adapter spoils bytes it sends to the host (``byte_fraction`` 0-1, ``burst_bytes`` N,
        optional ``seed``); ``"on": false`` ends it. Logged as a knob event with the node time."""
        fraction = float(req.get("byte_fraction", 0.0)) if on else 0.0
        burst = int(req.get("burst_bytes", 0)) if on else 0
        self.adapter.set_corruption(fraction, burst, req.get("seed"))
        t = self.node.clock()
        self.node.log({"t": t, "ev": "knob", "knob": "corrupt", "byte_fraction": fraction, "burst_bytes": burst})
        return {"ok": True, "t": t}

    def close(self) -> None:
        if self.control is not None:
            self.control.close()
        self.adapter.close()
        self.node.close()


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of the simulated CANopen node (shared by `python -m` and `alfs sim-stimulator canopen`)."""
    parser.add_argument("--node", type=int, default=5, help="node-ID (1-126, default 5)")
    parser.add_argument("--log", metavar="JSONL", help="write every received setpoint, output change and fault here")
    parser.add_argument("--control", metavar="SOCKET", help="Unix control socket for the fault knobs (mode 0600)")
    parser.add_argument("--link", metavar="PATH", help="also make PATH a symlink to the pty")
    parser.add_argument("--exit-with-parent", action="store_true",
                        help="exit when stdin closes (the starting process ended, even by kill -9)")


def build_parser(parser: argparse.ArgumentParser) -> None:
    """The options of `alfs sim-stimulator canopen` (same as ``python -m alfs.sim.canopen_node``)."""
    add_arguments(parser)


def run(args) -> int:
    """Run the node process until SIGTERM/SIGINT or the vanish knob; prints the pty on stdout."""
    from alfs.errors import ConfigError

    if not 1 <= args.node <= 126:
        raise ConfigError(f"--node {args.node}: expected a node-ID 1-126 (0x7F is the host)")
    runtime = NodeProcessRuntime(args.node, log_path=args.log, control_path=args.control, link=args.link).start()
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    if getattr(args, "exit_with_parent", False):
        def watch_stdin():
            fd = sys.stdin.fileno()                      # raw reads: no buffer lock held at interpreter exit
            while True:
                try:
                    if not os.read(fd, 4096):
                        break
                except OSError:
                    break
            stop.set()
        threading.Thread(target=watch_stdin, name="sim-canopen-parent", daemon=True).start()
    print(runtime.adapter.port, flush=True)
    print(f"(stimulator spec: canopen:slcan:{runtime.adapter.port}:node={args.node}:settle_s=0"
          + (f"; linked as {args.link}" if args.link else "") + ")", flush=True)
    try:
        while not stop.wait(0.1):
            if runtime.done.is_set():
                break
    finally:
        runtime.close()
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m alfs.sim.canopen_node",
                                     description="Simulated ALFS CANopen stimulator behind a simulated slcan adapter "
                                                 "on a pty. Prints the pty; open it with python-can's slcan interface.")
    add_arguments(parser)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    return run(args)


@dataclass
class NodeProcess:
    """Start and stop a node process (tests, demo): `port`, `log_path`, `control_path` once started."""

    node_id: int = 5
    workdir: Path = field(default_factory=lambda: Path("."))
    port: str = ""
    proc: subprocess.Popen | None = None

    @property
    def log_path(self) -> Path:
        return self.workdir / f"canopen_node{self.node_id}.jsonl"

    @property
    def control_path(self) -> Path:
        return self.workdir / f"canopen_node{self.node_id}.sock"

    def start(self, timeout_s: float = 20.0) -> "NodeProcess":
        self.workdir.mkdir(parents=True, exist_ok=True)
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "alfs.sim.canopen_node", "--node", str(self.node_id),
             "--log", str(self.log_path), "--control", str(self.control_path), "--exit-with-parent"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        deadline = time.monotonic() + timeout_s
        line = self.proc.stdout.readline().strip()
        if not line:
            err = self.proc.stderr.read() if self.proc.poll() is not None else ""
            raise RuntimeError(f"simulated CANopen node did not start: {err.strip()}")
        self.port = line
        while not self.control_path.exists():
            if time.monotonic() > deadline:
                raise RuntimeError("simulated CANopen node: control socket did not appear")
            time.sleep(0.01)
        return self

    def knob(self, cmd: str, **args) -> dict:
        return control(self.control_path, cmd, **args)

    def events(self) -> list[dict]:
        return read_log(self.log_path)

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        if self.proc is not None:
            for stream in (self.proc.stdin, self.proc.stdout, self.proc.stderr):
                if stream:
                    stream.close()

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()


if __name__ == "__main__":
    sys.exit(main())
