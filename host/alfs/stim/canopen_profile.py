"""The ALFS CANopen stimulator profile (version 1): object indices, PDO layouts, codes and timing.

Pure data and arithmetic, no I/O. The reference is the EDS file shipped as package data
(`eds_path()`, `host/alfs/stim/data/alfs_stim_canopen.eds`); docs/stimulator_canopen.md explains it
for a hardware team. The tests check every constant here against that EDS as parsed by the
`canopen` library, so a change of the profile is a change of the EDS first.

Layout in one paragraph: four RPDOs (host -> node, COB-ID 0x200/0x300/0x400/0x500 + node-ID) carry two
channels each, ``[alive counter u8][current ch a u16, 0.1 mA][pulse width ch a u8, 2 us][current ch b]
[pulse width ch b]`` (7 bytes, little endian); four TPDOs (node -> host, after every SYNC) carry the
statusword, the latched fault code and the alive counters of the setpoints used at that SYNC
(TPDO1), the applied currents of channels 1-4 and 5-8 (TPDO2, TPDO3) and the applied pulse widths
of channels 1-8 (TPDO4).
"""
from __future__ import annotations

import enum
import math
import struct
from dataclasses import dataclass
from functools import lru_cache
from importlib import resources
from pathlib import Path

# -- identity -------------------------------------------------------------------------------------
PROFILE_MAJOR = 1                      #: 0x1018sub3 bits 16-31
PRODUCT_CODE = 0x414C4653              #: 0x1018sub2, ASCII "ALFS"
EDS_NAME = "alfs_stim_canopen.eds"

# -- the host on the bus ----------------------------------------------------------------------------
HOST_NODE_ID = 0x7F                    #: the host's heartbeat producer node-ID (0x1016sub1 bits 16-23)
HOST_HEARTBEAT_PERIOD_S = 0.025        #: the host sends its heartbeat this often
HEARTBEAT_CONSUMER_MS = 100            #: the node zeroes when the host heartbeat is missing this long
NODE_HEARTBEAT_MS = 20                 #: 0x1017, written by the host at start-up
NODE_HEARTBEAT_TIMEOUT_S = 0.060
"""The host faults when the node heartbeat is missing this long: 3 periods (two heartbeats may be late or lost
before a fault), and short enough that the host's stop reaches a node that went silent within the 100 ms budget
(timeout + the driver's 5 ms check + the stop's frames: ~70 ms). With 25 ms / 100 ms the zero came 80-100 ms
after the silence, over the budget under load (fault campaign, can_silence / can_heartbeat)."""
NMT_STATE_OPERATIONAL = 0x05
NMT_STATE_STOPPED = 0x04
NMT_STATE_PRE_OPERATIONAL = 0x7F
NMT_STATE_BOOTUP = 0x00
NMT_STATE_NAMES = {0x00: "BOOT-UP", 0x04: "STOPPED", 0x05: "OPERATIONAL", 0x7F: "PRE-OPERATIONAL"}

# NMT command specifiers (CiA 301 7.2.8.3.1)
NMT_START = 0x01
NMT_STOP = 0x02
NMT_ENTER_PRE_OPERATIONAL = 0x80
NMT_RESET_NODE = 0x81
NMT_RESET_COMMUNICATION = 0x82

# -- COB-IDs (CiA 301 pre-defined connection set) ---------------------------------------------------
COB_NMT = 0x000
COB_SYNC = 0x080


def cob_emcy(node_id: int) -> int:
    return 0x080 + node_id


def cob_heartbeat(node_id: int) -> int:
    return 0x700 + node_id


def cob_rpdo(pdo: int, node_id: int) -> int:
    """COB-ID of RPDO `pdo` (1-4) of node `node_id`."""
    return 0x200 + 0x100 * (pdo - 1) + node_id


def cob_tpdo(pdo: int, node_id: int) -> int:
    """COB-ID of TPDO `pdo` (1-4) of node `node_id`."""
    return 0x180 + 0x100 * (pdo - 1) + node_id


# -- object indices ---------------------------------------------------------------------------------
IDX_DEVICE_TYPE = 0x1000
IDX_ERROR_REGISTER = 0x1001
IDX_ERROR_HISTORY = 0x1003
IDX_COB_SYNC = 0x1005
IDX_CYCLE_PERIOD = 0x1006              #: SYNC period in us (1 / stimulation frequency)
IDX_CONSUMER_HEARTBEAT = 0x1016        #: sub1: (producer node-ID << 16) | time_ms
IDX_PRODUCER_HEARTBEAT = 0x1017        #: ms
IDX_IDENTITY = 0x1018
IDX_ERROR_BEHAVIOUR = 0x1029
IDX_RPDO_COMM = 0x1400                 #: + pdo - 1
IDX_RPDO_MAP = 0x1600
IDX_TPDO_COMM = 0x1800
IDX_TPDO_MAP = 0x1A00
IDX_CONTROLWORD = 0x2000
IDX_STATUSWORD = 0x2001
IDX_FAULT_CODE = 0x2002
IDX_ALIVE = 0x2100                     #: sub = RPDO number
IDX_CURRENT_SETPOINT = 0x2101          #: sub = channel
IDX_PULSE_WIDTH_SETPOINT = 0x2102      #: sub = channel
IDX_APPLIED_ALIVE = 0x2110
IDX_APPLIED_CURRENT = 0x2111
IDX_APPLIED_PULSE_WIDTH = 0x2112
IDX_DEVICE_LIMITS = 0x2200             #: sub1 channels, 2 max current, 3/4 min/max pulse width, 5/6 min/max frequency
IDX_SYNC_TIMEOUT = 0x2201              #: ms

# -- encodings --------------------------------------------------------------------------------------
N_CHANNELS = 8
N_RPDO = 4
CHANNELS_PER_RPDO = 2
CURRENT_LSB_MA = 0.1                   #: 0x2101 / 0x2111 / 0x2200sub2
PULSE_WIDTH_LSB_US = 2.0               #: 0x2102 / 0x2112
FREQUENCY_LSB_HZ = 0.1                 #: 0x2200sub5/6
RPDO_STRUCT = struct.Struct("<BHBHB")  #: alive, current a, pulse width a, current b, pulse width b
TPDO1_STRUCT = struct.Struct("<HHBBBB")  #: statusword, fault code, applied alive counters 1-4
TPDO_CURRENTS_STRUCT = struct.Struct("<HHHH")
TPDO_PULSE_WIDTHS_STRUCT = struct.Struct("<8B")
SYNC_DLC = 0                           #: SYNC without counter (no 0x1019)


def rpdo_of_channel(channel: int) -> int:
    """The RPDO (1-4) that carries `channel` (1-8)."""
    return (channel - 1) // CHANNELS_PER_RPDO + 1


def channels_of_rpdo(pdo: int) -> tuple[int, int]:
    return (2 * pdo - 1, 2 * pdo)


def current_to_raw(current_ma: float) -> int:
    """Current in mA -> 0x2101 units (0.1 mA), rounded DOWN (a pulse is never stronger than asked)."""
    return int(math.floor(current_ma / CURRENT_LSB_MA + 1e-6))


def pulse_width_to_raw(pulse_width_us: float) -> int:
    """Pulse width in us -> 0x2102 units (2 us), rounded DOWN."""
    return int(math.floor(pulse_width_us / PULSE_WIDTH_LSB_US + 1e-6))


def raw_to_current_ma(raw: int) -> float:
    return round(raw * CURRENT_LSB_MA, 6)


def raw_to_pulse_width_us(raw: int) -> float:
    return round(raw * PULSE_WIDTH_LSB_US, 6)


def encode_rpdo(counter: int, a: tuple[int, int], b: tuple[int, int]) -> bytes:
    """One setpoint RPDO: `counter` and (current_raw, pulse_width_raw) of its two channels."""
    return RPDO_STRUCT.pack(counter & 0xFF, a[0], a[1], b[0], b[1])


def decode_rpdo(data: bytes) -> tuple[int, tuple[int, int], tuple[int, int]]:
    counter, ia, pwa, ib, pwb = RPDO_STRUCT.unpack(bytes(data))
    return counter, (ia, pwa), (ib, pwb)


# -- controlword / statusword -----------------------------------------------------------------------
class Control(enum.IntFlag):
    ENABLE = 0x0001
    FAULT_RESET = 0x0080


CONTROL_VALID_BITS = int(Control.ENABLE | Control.FAULT_RESET)


class Status(enum.IntFlag):
    ENABLED = 0x0001
    FAULT = 0x0002
    STIMULATING = 0x0004
    HOST_HEARTBEAT_OK = 0x0008
    SYNC_OK = 0x0010
    STALE_SETPOINT = 0x0020


@dataclass(frozen=True)
class NodeStatus:
    """TPDO1 decoded."""

    statusword: int
    fault_code: int
    applied_alive: tuple[int, int, int, int]

    @property
    def enabled(self) -> bool:
        return bool(self.statusword & Status.ENABLED)

    @property
    def faulted(self) -> bool:
        return bool(self.statusword & Status.FAULT)


def decode_tpdo1(data: bytes) -> NodeStatus:
    sw, fault, a1, a2, a3, a4 = TPDO1_STRUCT.unpack(bytes(data))
    return NodeStatus(sw, fault, (a1, a2, a3, a4))


# -- faults: the node's fault codes (0x2002, EMCY bytes 3-4, 0x1003 bits 16-31) ----------------------
class FaultCode(enum.IntEnum):
    NONE = 0x0000
    HOST_HEARTBEAT_LOST = 0x0001
    SYNC_LOST = 0x0002
    SETPOINT_TIMEOUT = 0x0003
    SETPOINT_OUT_OF_RANGE = 0x0004
    PDO_LENGTH = 0x0005
    BUS_OFF = 0x0006
    OUTPUT_STAGE = 0x0007
    INTERNAL = 0x0008


# EMCY error codes used by the profile (CiA 301 table 21; 0xFF01 device-specific)
EMCY_ERROR_RESET = 0x0000
EMCY_CURRENT_OUTPUT = 0x2300
EMCY_SOFTWARE_INTERNAL = 0x6100
EMCY_COMMUNICATION = 0x8100            #: used for SYNC loss (as CANopenNode does)
EMCY_HEARTBEAT = 0x8130                #: life guard / heartbeat error
EMCY_BUS_OFF_RECOVERED = 0x8140
EMCY_PDO_LENGTH = 0x8210
EMCY_RPDO_TIMEOUT = 0x8250
EMCY_SETPOINT_RANGE = 0xFF01

#: error register bits (0x1001, CiA 301 7.5.2.2)
ERR_REG_GENERIC = 0x01
ERR_REG_CURRENT = 0x02
ERR_REG_COMMUNICATION = 0x10
ERR_REG_MANUFACTURER = 0x80


@dataclass(frozen=True)
class FaultInfo:
    code: FaultCode
    emcy_code: int
    error_register: int
    what: str       # what the node saw
    action: str     # what the operator does


FAULTS: dict[FaultCode, FaultInfo] = {f.code: f for f in (
    FaultInfo(FaultCode.HOST_HEARTBEAT_LOST, EMCY_HEARTBEAT, ERR_REG_GENERIC | ERR_REG_COMMUNICATION,
              "the stimulator missed the host's heartbeat for 100 ms and stopped",
              "the host program stalled or the CAN link broke: check the CAN adapter and cable, then re-arm"),
    FaultInfo(FaultCode.SYNC_LOST, EMCY_COMMUNICATION, ERR_REG_GENERIC | ERR_REG_COMMUNICATION,
              "the stimulator received no SYNC for 100 ms while enabled and stopped",
              "the host's SYNC producer stopped or frames are lost: check the CAN link, then re-arm"),
    FaultInfo(FaultCode.SETPOINT_TIMEOUT, EMCY_RPDO_TIMEOUT, ERR_REG_GENERIC | ERR_REG_COMMUNICATION,
              "the stimulator received no fresh setpoint for 100 ms while enabled and stopped",
              "the host's control loop stalled: check the session log, then re-arm"),
    FaultInfo(FaultCode.SETPOINT_OUT_OF_RANGE, EMCY_SETPOINT_RANGE, ERR_REG_GENERIC | ERR_REG_MANUFACTURER,
              "the host sent a setpoint outside the stimulator's device limits; the stimulator stopped",
              "host software fault: do not re-arm, report it with the session recording"),
    FaultInfo(FaultCode.PDO_LENGTH, EMCY_PDO_LENGTH, ERR_REG_GENERIC | ERR_REG_COMMUNICATION,
              "a setpoint frame had the wrong length; the stimulator stopped",
              "another device uses the stimulator's COB-IDs or the host uses another profile: check node-IDs"),
    FaultInfo(FaultCode.BUS_OFF, EMCY_BUS_OFF_RECOVERED, ERR_REG_GENERIC | ERR_REG_COMMUNICATION,
              "the stimulator's CAN controller went bus-off and stopped",
              "check the CAN termination (120 ohm at both ends), the cable and the bitrate, then re-arm"),
    FaultInfo(FaultCode.OUTPUT_STAGE, EMCY_CURRENT_OUTPUT, ERR_REG_GENERIC | ERR_REG_CURRENT,
              "the stimulator's output stage reported a fault (over-current or open electrode) and stopped",
              "check the electrodes, their gel and leads, then re-arm"),
    FaultInfo(FaultCode.INTERNAL, EMCY_SOFTWARE_INTERNAL, ERR_REG_GENERIC | ERR_REG_MANUFACTURER,
              "the stimulator reported an internal fault and stopped",
              "power-cycle the stimulator; if it repeats, do not use it"),
)}

EMCY_NAMES = {
    EMCY_ERROR_RESET: "error reset",
    EMCY_CURRENT_OUTPUT: "current, device output side",
    EMCY_SOFTWARE_INTERNAL: "internal software",
    EMCY_COMMUNICATION: "communication (SYNC lost)",
    EMCY_HEARTBEAT: "heartbeat error",
    EMCY_BUS_OFF_RECOVERED: "recovered from bus-off",
    EMCY_PDO_LENGTH: "PDO not processed (length error)",
    EMCY_RPDO_TIMEOUT: "RPDO timeout",
    EMCY_SETPOINT_RANGE: "setpoint out of range",
}


def emcy_payload(emcy_code: int, error_register: int, fault: int, detail: bytes = b"") -> bytes:
    """EMCY data: code u16, error register u8, then the node's fault code u16 and 3 detail bytes."""
    return struct.pack("<HBH3s", emcy_code, error_register, fault, bytes(detail[:3]).ljust(3, b"\0"))


def describe_fault(fault_code: int) -> str:
    """Operator text for a node fault code: what happened and what to do."""
    try:
        info = FAULTS[FaultCode(fault_code)]
    except ValueError:
        return f"unknown fault code 0x{fault_code:04X} (not in profile {PROFILE_MAJOR}): stop and check the stimulator"
    except KeyError:
        return "no fault"
    return f"{info.what}; {info.action}"


def describe_emcy(emcy_code: int, error_register: int, manufacturer: bytes) -> str:
    """Operator text for an EMCY frame of a profile node."""
    name = EMCY_NAMES.get(emcy_code, "unknown")
    fault = int.from_bytes(bytes(manufacturer[:2]).ljust(2, b"\0"), "little")
    text = f"EMCY 0x{emcy_code:04X} ({name}, error register 0x{error_register:02X})"
    if fault:
        text += f", fault 0x{fault:04X}: {describe_fault(fault)}"
        if fault == FaultCode.SETPOINT_OUT_OF_RANGE and len(manufacturer) >= 3 and manufacturer[2]:
            text += f" (channel {manufacturer[2]})"
    return text


# -- the EDS ----------------------------------------------------------------------------------------
def eds_path() -> Path:
    """Path of the profile's EDS inside the installed package."""
    return Path(str(resources.files("alfs.stim").joinpath("data", EDS_NAME)))


@lru_cache(maxsize=None)
def _eds_text() -> str:
    return eds_path().read_text(encoding="ascii")


def load_od(node_id: int):
    """The profile's object dictionary for `node_id` (a fresh `canopen.ObjectDictionary`)."""
    import io

    from canopen.objectdictionary.eds import import_eds
    return import_eds(io.StringIO(_eds_text()), node_id)


@dataclass(frozen=True)
class ProfileLimits:
    """0x2200 in physical units."""

    n_channels: int
    max_current_ma: float
    min_pulse_width_us: float
    max_pulse_width_us: float
    min_frequency_hz: float
    max_frequency_hz: float

    @classmethod
    def from_raw(cls, raw: dict[int, int]) -> "ProfileLimits":
        """From the raw 0x2200 sub-index values {1: channels, 2: current (0.1 mA), ...}."""
        return cls(n_channels=raw[1], max_current_ma=raw_to_current_ma(raw[2]),
                   min_pulse_width_us=float(raw[3]), max_pulse_width_us=float(raw[4]),
                   min_frequency_hz=round(raw[5] * FREQUENCY_LSB_HZ, 6),
                   max_frequency_hz=round(raw[6] * FREQUENCY_LSB_HZ, 6))


@lru_cache(maxsize=None)
def eds_limits() -> ProfileLimits:
    """The device limits the EDS declares (defaults of 0x2200)."""
    od = load_od(1)
    return ProfileLimits.from_raw({s: od[IDX_DEVICE_LIMITS][s].default for s in range(1, 7)})
