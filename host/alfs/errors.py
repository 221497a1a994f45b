"""The one exception root of the alfs package.

Every error a user can meet derives from `AlfsError`; each subclass also derives from the
matching builtin (so `except ValueError` keeps working) and its message says what was wrong
and what to do (file, field or port, and what was expected).
"""


class AlfsError(Exception):
    """Root of all alfs errors."""


class ConfigError(AlfsError, ValueError):
    """A file, field or argument does not hold what was expected."""


class ProtocolError(AlfsError, ValueError):
    """The byte stream does not follow docs/protocol.md."""


class ProtocolVersionError(ProtocolError):
    """The device speaks another protocol version than this host."""


class LinkError(AlfsError, OSError):
    """A port could not be opened, or it vanished and did not come back."""


class SolverError(AlfsError, RuntimeError):
    """An optimisation did not reach a solution; its status is in the message."""


class InfeasibleError(SolverError):
    """The problem has no solution within its bounds."""


class StimulatorError(AlfsError, RuntimeError):
    """A stimulator did not answer, refused a command or reported a fault; the message names the device."""


class RecorderError(AlfsError, OSError):
    """The session recording could not be written (disk full, I/O error) or its writer fell behind;
    the message names the file and says what is in it."""


class RecordingFormatError(ConfigError):
    """A file given as a session recording is not one, or is of a format version this alfs does not read."""


class EmgStreamError(AlfsError, RuntimeError):
    """The EMG stream was not found, is ambiguous, does not match what was expected, or failed during a
    session; the message names the stream (name, source id, host) and lists what exists."""


class StimulatorNackError(StimulatorError):
    """The stimulator answered a command with an error code (refused parameters, wrong mode, busy)."""


class StimulatorSilentError(StimulatorError):
    """The stimulator did not answer within its maximum response time (or not at all)."""


class StimulatorCorruptError(StimulatorError):
    """A reply from the stimulator failed its checksum or length check (a disturbed link)."""


class StimulatorPortError(StimulatorError):
    """The stimulator's port or bus vanished (cable pulled, device switched off, adapter gone)."""


class StimulatorStoppedError(StimulatorError):
    """A setpoint was refused because the driver was stopped (a fault or an operator stop); open it again."""


class DeviceError(AlfsError, RuntimeError):
    """The sensor refused a command or failed it (e.g. its EEPROM did not keep a write)."""


class ArmRefusedError(AlfsError, RuntimeError):
    """The session refused to arm stimulation: the message lists every reason and what to do (the recording
    failed, the key input ended, the start-up re-tare moved beyond the record's limit, the supply is at the
    brown-out level)."""
