"""A sensor that reboots under the session is reported (issue 12; campaign scenario sensor_reset): before the fix
the loop ignored the boot IDENTIFY and the recording held no event naming the reboot.

The reference is the link's own rule (docs/host_link.md, `alfs.link.sensor_link`): an IDENTIFY frame right after
the REPLY to an IDENTIFY command answers it (a reconnection asks); any other IDENTIFY is the one the firmware
sends at boot."""
from alfs.link.sensor_link import Received
from alfs.protocol import constants as C
from alfs.protocol.frames import IdentifyFrame, ReplyFrame, StatusFrame
from alfs.session.loop import SessionLoop
from alfs.stim.faults import Fault, FaultKind

IDENT = IdentifyFrame(2, 0, 0, 0x1234ABCD, 0x00000007, 576)


class _Gov:
    def __init__(self):
        self.raised = []

    def fault(self, kind, message):
        self.raised.append((kind, message))
        return Fault(kind, message, 0.0)


class _Sink:
    def __init__(self):
        self.events = []

    def event(self, kind, code, message, source, t_s):
        self.events.append((kind, code, message))

    def frame(self, rx):
        pass


class _Pipe:
    fusion = "off"

    def check(self, now):
        return None


class _Link:
    def __init__(self, frames):
        self.q = [Received(f, 1.0 + 0.01 * i, connection=1) for i, f in enumerate(frames)]

    def read(self, timeout_s=None):
        return self.q.pop(0) if self.q else None


def _run(frames, board=0x7):
    gov, sink = _Gov(), _Sink()
    seen = []
    loop = SessionLoop(_Pipe(), _Link(frames), sink, gov, None, clock=lambda: 2.0)
    loop.expected_board_id = board
    loop.on_sensor_reboot = lambda f, same: seen.append(same)
    loop.step(0.0)
    return gov, sink, seen


def test_an_unasked_identify_is_a_reboot_fault_with_an_event_and_the_reset_cause():
    status = StatusFrame(10, 0, 0, C.RESET_WATCHDOG_MARKER | C.RESET_WATCHDOG, 0, 0, 8000, 8000, 0)
    gov, sink, seen = _run([IDENT, status])
    assert [k for k, _ in gov.raised] == [FaultKind.sensor_reset]
    codes = [c for _, c, _ in sink.events]
    assert "sensor_reboot" in codes and "sensor_reset" in codes and "sensor_reset_cause" in codes
    msg = next(m for _, c, m in sink.events if c == "sensor_reboot")
    assert "rebooted" in msg and "00000007" in msg and "ANOTHER BOARD" not in msg
    cause = next(m for _, c, m in sink.events if c == "sensor_reset_cause")
    assert "watchdog" in cause
    assert seen == [True]
    full = FaultKind.sensor_reset.message(gov.raised[0][1])
    assert "restarted" in full.split("What to do:")[0] and "battery" in full.split("What to do:")[1]


def test_the_answer_to_an_identify_command_is_not_a_reboot():
    gov, sink, seen = _run([ReplyFrame(int(C.CommandCode.IDENTIFY), 3, C.RESULT_OK, 100), IDENT])
    assert gov.raised == [] and seen == [] and not any(c == "sensor_reboot" for _, c, _ in sink.events)


def test_a_reboot_as_another_board_says_so():
    gov, sink, seen = _run([IDENT], board=0x8)
    assert seen == [False]
    assert "ANOTHER BOARD" in gov.raised[0][1] and "00000008" in gov.raised[0][1]
