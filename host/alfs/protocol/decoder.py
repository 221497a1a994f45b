"""Byte-fed decoder of protocol v2: ``Decoder().feed(data) -> list[Frame]``, no I/O.

It splits the stream on the 0x00 delimiter and checks each chunk in this order (docs/protocol.md,
"What a receiver checks"): encoded length (at most 19 bytes), COBS (the `cobs` package, a C
extension: faster than a Python loop, see bench/bench_decoder.py), decoded length (3..18 bytes),
CRC-16/ALFS (a chunk that fails it is tried as a protocol v1 frame: header 0x1T with a good
CRC-16/DNP), version, type, the type's (or the command code's) body length, then the fields.
A chunk that fails any check is discarded whole and counted; the decoder is back in step at the
next delimiter, so garbage costs at most the frame it lands in (two, if it eats a delimiter).
Nothing it is fed makes it raise: every malformed input ends in a counter.

A well-formed frame of another version (good CRC for that version) is never accepted and never
ends anything by itself: only `FOREIGN_VERSION_RUN` (8) of them in a row of one version, with no
frame of ours in between, set `foreign_version` (the device speaks another protocol; the link
then stops with a clear message). One corrupted frame, or two around a corrupted delimiter, can
never get there.

Counters (`Decoder.stats`, a `DecoderStats`), see also docs/host_link.md:

frames_ok
    Frames accepted and returned.
cobs_errors, length_errors, crc_errors
    Chunks rejected by COBS decoding, by length (encoded chunk longer than 19 bytes,
    decoded frame outside 3..18 bytes, or a known type/command with another body length), or by CRC.
unknown_type, version_mismatch
    Frames with a good CRC but an unknown type / another protocol version (the latter also
    sets `last_foreign_version`).
malformed_commands
    COMMAND frames with a good CRC but an unknown code or a SET_BOARD_ID whose check word is
    not the complement of its id (seen by simulated devices).
field_errors
    Frames with a good CRC and length but an impossible field (SAMPLE chip > 1).
bytes_discarded
    Wire bytes (delimiters included) that did not end in an accepted frame.
resyncs
    Times the decoder lost step: runs of consecutive chunks rejected for COBS, length or
    CRC (a good frame with another version or type does not lose step).
seq_gaps[chip]
    Samples missing by sequence number, u16 wrap-aware. A TIMEOUT marker carries the next
    seq and does not consume it. Tracking restarts (without counting) at an IDENTIFY frame,
    which the device sends at boot, when seq starts again at 0.
seq_gap_events[chip]
    Number of distinct gaps (each jump in seq counts once).
"""
from dataclasses import dataclass, field, fields as dc_fields
import logging
import struct

from cobs import cobs

from alfs.protocol import constants as C
from alfs.protocol.crc import CRC16_TABLE, crc16_dnp
from alfs.protocol.frames import (
    CommandFrame,
    HealthFrame,
    IdentifyFrame,
    ReplyFrame,
    SampleFrame,
    StatusFrame,
)

#: Wire length (COBS overhead byte and delimiter included) of a frame of each device type, and the shortest.
DEVICE_WIRE_LENGTH = {t: n + C.CRC_LENGTH + 2 for t, n in C.BODY_LENGTH.items() if t != C.TYPE_COMMAND}
MIN_DEVICE_WIRE_LENGTH = min(DEVICE_WIRE_LENGTH.values())

log = logging.getLogger(__name__)

_SAMPLE = struct.Struct("<xBHIi")
_STATUS = struct.Struct("<xIHBBBBHHB")
_IDENTIFY = struct.Struct("<xBBBIIH")
_REPLY = struct.Struct("<xBBBI")
_HEALTH = struct.Struct("<xHHBBB")
_COMMAND = struct.Struct("<xBB")
_SET_BOARD_ID_ARGS = struct.Struct("<3xII")
_SET_BOARD_ID = int(C.CommandCode.SET_BOARD_ID)


@dataclass
class DecoderStats:
    """Integer counters of a `Decoder` (meanings in the module docstring)."""

    frames_ok: int = 0
    crc_errors: int = 0
    cobs_errors: int = 0
    length_errors: int = 0
    unknown_type: int = 0
    version_mismatch: int = 0
    malformed_commands: int = 0
    field_errors: int = 0
    bytes_in: int = 0
    bytes_discarded: int = 0
    resyncs: int = 0
    seq_gaps: list = field(default_factory=lambda: [0, 0])
    seq_gap_events: list = field(default_factory=lambda: [0, 0])

    @property
    def frames_rejected(self) -> int:
        """All chunks rejected, whatever the reason."""
        return (self.crc_errors + self.cobs_errors + self.length_errors + self.unknown_type
                + self.version_mismatch + self.malformed_commands + self.field_errors)

    def as_dict(self) -> dict:
        """Plain dict copy (lists copied)."""
        out = {}
        for f in dc_fields(self):
            v = getattr(self, f.name)
            out[f.name] = list(v) if isinstance(v, list) else v
        return out


class Decoder:
    """Stateful protocol v2 decoder; feed it bytes as they arrive.

    Parameters
    ----------
    foreign_run : int
        Well-formed frames of one other version in a row (no frame of ours between them) that
        declare a version mismatch (`foreign_version`); default ``FOREIGN_VERSION_RUN`` = 8.

    Attributes
    ----------
    stats : DecoderStats
        Counters, updated by every `feed`.
    last_foreign_version : int or None
        The version nibble of the last well-formed frame of another version.
    foreign_version : int or None
        Set (and kept) once `foreign_run` well-formed frames of that version came in a row: the
        device speaks another protocol.
    """

    def __init__(self, foreign_run: int = C.FOREIGN_VERSION_RUN):
        if int(foreign_run) < 3:
            raise ValueError(f"foreign_run must be >= 3 (one error can damage two frames), got {foreign_run!r}")
        self.foreign_run = int(foreign_run)
        self.stats = DecoderStats()
        self.last_foreign_version = None
        self.foreign_version = None
        self._run_version = None
        self._run_length = 0
        self._buf = b""
        self._overlong_bytes = 0     # bytes of a run with no delimiter, longer than any frame
        self._in_step = True         # False after a rejected chunk until a good one
        self._next_seq = [None, None]

    # -- public -----------------------------------------------------------------------------
    def feed(self, data) -> list:
        """Decode what `data` completes; keep the rest for the next call.

        Parameters
        ----------
        data : bytes-like
            Any bytes, of any length (0 included). Non-bytes-like objects raise TypeError.

        Returns
        -------
        list of SampleFrame, StatusFrame, IdentifyFrame, ReplyFrame, CommandFrame
            The frames accepted, in wire order.
        """
        data = memoryview(data).tobytes()
        st = self.stats
        st.bytes_in += len(data)
        if self._buf:
            data = self._buf + data
            self._buf = b""
        parts = data.split(b"\x00")
        tail = parts.pop()
        out = []
        start = 0
        if self._overlong_bytes:
            if not parts:
                self._overlong_bytes += len(tail)
                return out
            self._reject_framing("length_errors", self._overlong_bytes + len(parts[0]) + 1)
            self._overlong_bytes = 0
            start = 1
        for i in range(start, len(parts)):
            chunk = parts[i]
            if chunk:
                frame = self._chunk(chunk)
                if frame is not None:
                    out.append(frame)
        if len(tail) > C.MAX_ENCODED_LENGTH:
            self._overlong_bytes = len(tail)
        else:
            self._buf = tail
        return out

    def discard_partial(self) -> int:
        """Drop a partly received frame (call when the port was reopened); returns its size.

        The bytes count as discarded; the next byte is taken as the start of a frame.
        """
        n = len(self._buf) + self._overlong_bytes
        if n:
            self.stats.bytes_discarded += n
            if self._in_step:
                self.stats.resyncs += 1
            self._in_step = False
        self._buf = b""
        self._overlong_bytes = 0
        return n

    def restart_seq_tracking(self) -> None:
        """Forget the expected next seq of both chips (the device rebooted)."""
        self._next_seq = [None, None]

    @property
    def pending_bytes(self) -> int:
        """Bytes held waiting for a delimiter."""
        return len(self._buf) + self._overlong_bytes

    def wire_bytes_missing(self) -> int:
        """How many more wire bytes (delimiter included) the frame in progress needs at least; 0 at a frame
        boundary. From the header of the partial frame (the byte after COBS's first code byte: a header is
        never 0x00) and the body length of its type; 1 when that cannot be known (garbage, another version,
        an unknown type, a COMMAND echo). A reader may wait for that many bytes before waking
        (`alfs.link.SensorLink`): fewer wake-ups, and the frame is complete no later.
        """
        if self._overlong_bytes:
            return 1
        buf = self._buf
        if not buf:
            return 0
        if len(buf) < 2:
            return MIN_DEVICE_WIRE_LENGTH - len(buf)
        header = buf[1]
        kind = header & 0x0F
        body = C.BODY_LENGTH.get(kind)
        if header >> 4 != C.PROTOCOL_VERSION or body is None or kind == C.TYPE_COMMAND:
            return 1
        return max(1, body + C.CRC_LENGTH + 2 - len(buf))

    # -- internals --------------------------------------------------------------------------
    def _reject_framing(self, counter, n_bytes):
        st = self.stats
        setattr(st, counter, getattr(st, counter) + 1)
        st.bytes_discarded += n_bytes
        if self._in_step:
            st.resyncs += 1
            self._in_step = False
        log.debug("rejected %d bytes (%s)", n_bytes, counter)

    def _reject_content(self, counter, n_bytes):
        st = self.stats
        setattr(st, counter, getattr(st, counter) + 1)
        st.bytes_discarded += n_bytes
        self._in_step = True
        if counter != "version_mismatch":
            self._run_length = 0   # a well-formed frame of our version (unknown type, bad field)
        log.debug("rejected %d-byte frame (%s)", n_bytes, counter)

    def _foreign(self, version, n_wire):
        """A well-formed frame of another version: counted, never accepted; a run may declare it."""
        self.last_foreign_version = version
        self._reject_content("version_mismatch", n_wire)
        if version == self._run_version:
            self._run_length += 1
        else:
            self._run_version, self._run_length = version, 1
        if self._run_length >= self.foreign_run and self.foreign_version is None:
            self.foreign_version = version
            log.warning("%d well-formed protocol v%d frames in a row: the device speaks another protocol",
                        self._run_length, version)

    def _chunk(self, chunk):
        n_wire = len(chunk) + 1
        if n_wire - 1 > C.MAX_ENCODED_LENGTH:
            self._reject_framing("length_errors", n_wire)
            return None
        try:
            dec = cobs.decode(chunk)
        except cobs.DecodeError:
            self._reject_framing("cobs_errors", n_wire)
            return None
        m = len(dec)
        if m < C.MIN_DECODED_LENGTH or m > C.MAX_DECODED_LENGTH:
            self._reject_framing("length_errors", n_wire)
            return None
        table = CRC16_TABLE
        crc = C.CRC_INIT
        for b in dec[:-2]:
            crc = (crc >> 8) ^ table[(crc ^ b) & 0xFF]
        h = dec[0]
        got = dec[-2] | (dec[-1] << 8)
        if crc ^ C.CRC_XOROUT != got:
            if h >> 4 == C.LEGACY_VERSION and crc16_dnp(dec[:-2]) == got:
                self._foreign(C.LEGACY_VERSION, n_wire)     # a v1 device
            else:
                self._reject_framing("crc_errors", n_wire)
            return None
        if h >> 4 != C.PROTOCOL_VERSION:
            self._foreign(h >> 4, n_wire)
            return None
        ftype = h & 0x0F
        expected = C.BODY_LENGTH.get(ftype)
        if expected is None:
            self._reject_content("unknown_type", n_wire)
            return None
        body_len = m - 2
        if ftype == C.TYPE_COMMAND:
            frame = self._command(dec, body_len, n_wire)
        elif body_len != expected:
            self._reject_framing("length_errors", n_wire)
            return None
        elif ftype == C.TYPE_SAMPLE:
            frame = self._sample(dec, n_wire)
        elif ftype == C.TYPE_STATUS:
            frame = StatusFrame(*_STATUS.unpack_from(dec))
        elif ftype == C.TYPE_HEALTH:
            frame = HealthFrame(*_HEALTH.unpack_from(dec))
        elif ftype == C.TYPE_IDENTIFY:
            frame = IdentifyFrame(*_IDENTIFY.unpack_from(dec))
            self.restart_seq_tracking()
        else:  # TYPE_REPLY
            frame = ReplyFrame(*_REPLY.unpack_from(dec))
        if frame is not None:
            self.stats.frames_ok += 1
            self._in_step = True
            self._run_length = 0        # a frame of ours: no run of foreign ones
        return frame

    def _command(self, dec, body_len, n_wire):
        if body_len < C.BODY_LENGTH[C.TYPE_COMMAND]:
            self._reject_framing("length_errors", n_wire)
            return None
        code, token = _COMMAND.unpack_from(dec)
        expected = C.COMMAND_BODY_LENGTH.get(code)
        if expected is None:
            self._reject_content("malformed_commands", n_wire)
            return None
        if body_len != expected:
            self._reject_framing("length_errors", n_wire)
            return None
        if code != _SET_BOARD_ID:
            return CommandFrame(code, token)
        board_id, check = _SET_BOARD_ID_ARGS.unpack_from(dec)
        if check != ~board_id & 0xFFFFFFFF:
            self._reject_content("malformed_commands", n_wire)
            return None
        return CommandFrame(code, token, board_id)

    def _sample(self, dec, n_wire):
        chip, seq, t_us, packed = _SAMPLE.unpack_from(dec)
        if chip >= C.N_CHIPS:
            self._reject_content("field_errors", n_wire)
            return None
        value = ((packed & 0xFFFFFF) ^ 0x800000) - 0x800000
        flags = (packed >> 24) & 0xFF
        nxt = self._next_seq[chip]
        if nxt is not None and seq != nxt:
            self.stats.seq_gaps[chip] += (seq - nxt) & 0xFFFF
            self.stats.seq_gap_events[chip] += 1
        self._next_seq[chip] = seq if flags & C.FLAG_TIMEOUT else (seq + 1) & 0xFFFF
        return SampleFrame(chip, seq, t_us, value, flags)
