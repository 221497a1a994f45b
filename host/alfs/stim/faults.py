"""Why stimulation stopped: the fault kinds of the stimulation side, each with an operator message.

Every fault latches the governor (`alfs.stim.governor.Governor`) in its FAULT state: all channels at
zero at once (no ramp down), the stimulator stopped, until the operator re-arms with a reason. The
message an operator sees is ``summary`` (what happened) + the detail of this occurrence + ``action``
(what to do). The values are stable strings: they go into recordings (``events/``) and logs.
"""
from __future__ import annotations

from dataclasses import dataclass
from enum import Enum


class FaultKind(Enum):
    """A reason for zero stimulation. ``kind.value`` is the recorded name; ``kind.summary`` and
    ``kind.action`` are the operator-facing sentences (what happened, what to do)."""

    def __new__(cls, value: str, summary: str, action: str):
        member = object.__new__(cls)
        member._value_ = value
        member.summary = summary
        member.action = action
        return member

    stale_force = (
        "stale_force",
        "No fresh pushrim force sample reached the control loop in time.",
        "Check the sensor: Bluetooth link, battery, `alfs check-sensor`. Re-arm once the force trace is live.")
    force_invalid = (
        "force_invalid",
        "A pushrim force sample was not a valid measurement (a chip saturated or reported a fault, or the "
        "calibrated force was not a number).",
        "Check the sensor with `alfs check-sensor` (load-cell cables, HX711 board, supply) and that the "
        "calibration record is this sensor's. Re-arm once the force trace is plausible.")
    stale_emg = (
        "stale_emg",
        "No fresh EMG samples arrived from the amplifier in time.",
        "Check the EMG amplifier and its LSL stream (electrodes, cables, amplifier software). Re-arm once the "
        "EMG traces are live.")
    emg_flat = (
        "emg_flat",
        "An EMG channel of a stimulated muscle went flat: its signal is no longer a live electrode's "
        "(electrode off, lead broken, channel dead).",
        "Check that muscle's EMG electrode (contact, gel) and its lead to the amplifier. Re-arm once its trace "
        "shows signal again.")
    emg_invalid = (
        "emg_invalid",
        "The EMG amplifier sent samples the session cannot use (NaN or infinite values, or a chunk of the "
        "wrong shape).",
        "Check the amplifier and its software (a channel overloaded or a driver fault). Re-arm once the EMG "
        "traces are live; restart the amplifier if it repeats.")
    emg_lost = (
        "emg_lost",
        "The EMG stream was lost: its LSL outlet closed or its machine went away. The session does not "
        "reconnect to it by itself (a stream that comes back may be another source).",
        "Check the amplifier and its LSL software and the network, then restart the session.")
    emg_source_changed = (
        "emg_source_changed",
        "The EMG stream can no longer be trusted to be this participant's: another outlet now matches its name "
        "and source id, or the amplifier's clock was reset (its software restarted).",
        "Make sure only this participant's amplifier publishes that stream name and source id (stop the other "
        "outlet), then restart the session.")
    emg_clock = (
        "emg_clock",
        "The EMG stream's sample times no longer match when the samples arrive (the amplifier's clock jumped "
        "or its clock offset is wrong): its EMG would be matched to the wrong moments of the push.",
        "Check the amplifier's software and the clocks of its machine and this one (no clock change during a "
        "session); re-arm once the session shows the EMG times consistent again (event emg_clock_jump_end), "
        "restart the amplifier's software if it does not recover.")
    emg_overflow = (
        "emg_overflow",
        "The session could not read the EMG fast enough and EMG chunks were dropped.",
        "The host is overloaded: close other programs, then restart the session.")
    sensor_reset = (
        "sensor_reset",
        "The pushrim sensor restarted during the session (it sent its boot identification unasked: a watchdog "
        "or brown-out reset, or its supply was interrupted); its sample numbers and clock started again.",
        "Check the sensor's battery and supply connector (a brown-out reset means a weak battery: charge or "
        "replace it); the next event names the reset's cause. The calibration stays valid (its zero offsets "
        "are kept by the host across the reboot): re-arm once the force trace is live. If it repeats, end the "
        "session and check the board with `alfs check-sensor`.")
    controller_error = (
        "controller_error",
        "The controller failed to produce activations.",
        "Read the error in the log; restart the session if it repeats. Re-arm only once the cause is understood.")
    invalid_command = (
        "invalid_command",
        "The controller produced an invalid value (not a number, infinite, negative or out of range).",
        "This is a software fault: stop the session and report the log. Do not re-arm until it is fixed.")
    watchdog = (
        "watchdog",
        "The control loop stopped sending commands (the governor's watchdog lapsed).",
        "The host program is stalled or overloaded: close other programs, check the log. Re-arm when the "
        "loop runs again.")
    stimulator_nack = (
        "stimulator_nack",
        "The stimulator refused a command.",
        "Check the stimulator's display for its mode; check the profile's values. Re-arm to re-initialise it.")
    stimulator_error = (
        "stimulator_error",
        "The stimulator reported an error and stopped stimulating.",
        "Check the electrodes and cables and the stimulator's emergency switch, then re-arm.")
    stimulator_silent = (
        "stimulator_silent",
        "The stimulator did not answer in time.",
        "Check that the stimulator is on and in ScienceMode / operational, and its USB/CAN cable. Re-arm once "
        "it answers.")
    stimulator_corrupt = (
        "stimulator_corrupt",
        "A reply from the stimulator was garbled (checksum or length wrong): the link is disturbed.",
        "Check the USB/CAN cable and keep it away from the stimulation leads; re-arm. Replace the cable if it "
        "repeats.")
    stop_unconfirmed = (
        "stop_unconfirmed",
        "The stimulator did not confirm the stop: it refused or did not answer the zero and the stop command, so "
        "it may still be stimulating.",
        "Press the stimulator's own stop button or switch it off NOW. The host has stopped sending it anything, "
        "so its own watchdog ends the output within its timeout (RehaStim2: 1.2 s); check the device and its "
        "cable before re-arming.")
    can_adapter_error = (
        "can_adapter_error",
        "The host's CAN adapter reported an error: its CAN controller is bus-off or in an error state, so no "
        "frame reaches the stimulator.",
        "Check the CAN wiring (CAN_H/CAN_L not swapped or shorted), the 120 ohm termination at both ends of "
        "the bus and that the adapter's bitrate matches the node's; unplug and replug the adapter, then "
        "restart the session. The node zeroes on its own when the host's SYNC/heartbeat stops.")
    port_gone = (
        "port_gone",
        "The stimulator's port vanished (cable pulled, device switched off or adapter gone).",
        "Reconnect the stimulator and restart the session. The stimulator's own watchdog stops its output "
        "within its timeout.")
    operator_stop = (
        "operator_stop",
        "Stimulation was stopped from the operator's side (a stop, or the operator's key input ended).",
        "Re-arm with a reason when ready to continue. If the key input ended, the session ends: start a new "
        "one from a terminal, or keep the program that sends the keys running.")
    signal = (
        "signal",
        "The program received a signal that ends or suspends it (Ctrl-C, SIGTERM, SIGHUP when its terminal "
        "closed, SIGQUIT, or Ctrl-Z).",
        "Stimulation was stopped first. After Ctrl-Z and `fg`, re-arm with a reason; otherwise start the "
        "program again to continue.")
    exception = (
        "exception",
        "An unexpected error happened in the program.",
        "Stimulation was stopped. Report the log (it has the traceback); restart the session.")
    recorder_error = (
        "recorder_error",
        "The recording could not keep up or failed to write.",
        "Check the disk (space, permissions). Stimulation is stopped so that nothing goes unrecorded. If the "
        "recording itself failed, arming is refused for the rest of the session: end it and start a new one "
        "with --record on a disk with space; if only one record could not be queued, re-arm.")

    def message(self, detail: str = "") -> str:
        """The operator text: what happened, this occurrence's detail, what to do."""
        parts = [self.summary]
        if detail:
            parts.append(detail.rstrip(".") + ".")
        parts.append("What to do: " + self.action)
        return " ".join(parts)


@dataclass(frozen=True)
class Fault:
    """One latched fault: its kind, the detail of this occurrence and when (governor clock, s)."""

    kind: FaultKind
    detail: str
    t_s: float
    thread: str = ""

    @property
    def message(self) -> str:
        return self.kind.message(self.detail)

    def __str__(self) -> str:
        return f"[{self.kind.value}] {self.message}"
