"""Open a serial port by name or pyserial URL, with errors that list the ports that exist."""
import errno
import glob
import logging
import os

import serial
import serial.tools.list_ports

from alfs.errors import LinkError

log = logging.getLogger(__name__)


def available_ports() -> list[str]:
    """Serial ports a user could mean: USB/UART ports pyserial finds, and bound rfcomm nodes.

    ptys are not listed (every terminal has one); the simulator prints its own.
    """
    ports = set()
    try:
        for info in serial.tools.list_ports.comports():
            ports.add(info.device)
    except Exception as exc:  # pragma: no cover - platform specific enumeration failure
        log.debug("list_ports failed: %s", exc)
    ports.update(glob.glob("/dev/rfcomm*"))
    return sorted(ports)


def describe_available() -> str:
    """Human text for error messages: the ports there are, or how to get one."""
    ports = available_ports()
    if ports:
        return "ports present: " + ", ".join(ports)
    return ("no serial ports present (pair the HC-05 and bind it with `rfcomm bind 0 <MAC>` "
            "for /dev/rfcomm0, or run `alfs sim-sensor` for a simulated ALFS)")


def is_url(port: str) -> bool:
    """True for pyserial URLs (loop://, socket://host:port, rfc2217://, ...)."""
    return "://" in port


class PortInUseError(LinkError):
    """The port is held (locked) by another program."""


def _lock_holders(target: str) -> list[int]:
    """Processes holding an flock/POSIX lock on `target` (Linux ``/proc/locks``, whose third-from-last
    field is ``MAJOR:MINOR:INODE`` of the locked file: device numbers in hex, the inode in decimal)."""
    try:
        st = os.stat(target)
        with open("/proc/locks", encoding="ascii", errors="replace") as fh:
            lines = fh.read().splitlines()
    except OSError:
        return []
    want = (os.major(st.st_dev), os.minor(st.st_dev), st.st_ino)
    pids = []
    for line in lines:
        fields = line.split()
        if "->" in fields:                      # a process waiting for the lock, not holding it
            continue
        for i, field in enumerate(fields):
            if field.count(":") == 2 and i > 0 and fields[i - 1].isdigit():
                try:
                    major, minor, inode = field.split(":")
                    key = (int(major, 16), int(minor, 16), int(inode))
                except ValueError:
                    break
                if key == want and int(fields[i - 1]) not in pids:
                    pids.append(int(fields[i - 1]))
                break
    return pids


def _name_of(pid: int) -> str:
    try:
        with open(f"/proc/{pid}/comm", encoding="utf-8", errors="replace") as fh:
            return f"pid {pid} ({fh.read().strip()})"
    except OSError:
        return f"pid {pid}"


THIS_PROGRAM = "this program"


def port_holders(port: str) -> list[str]:
    """Who else holds `port`, as "pid NNN (name)" (Linux /proc; best effort, [] elsewhere).

    The processes holding its lock when there are any (the program an exclusive open collides with,
    this one included, as `THIS_PROGRAM`: the same port given for two devices); otherwise the other
    processes that have it open. A simulated device holding the other end of a pty neither locks
    the port nor has its path open, so it is never named.
    """
    try:
        target = os.path.realpath(port)
        me = os.getpid()
        locked = _lock_holders(target)
        if locked:
            return [THIS_PROGRAM if pid == me else _name_of(pid) for pid in locked]
        found = []
        for pid in os.listdir("/proc"):
            if not pid.isdigit() or int(pid) == me:
                continue
            fd_dir = f"/proc/{pid}/fd"
            try:
                fds = os.listdir(fd_dir)
            except OSError:
                continue
            for fd in fds:
                try:
                    if os.readlink(f"{fd_dir}/{fd}") == target:
                        found.append(_name_of(int(pid)))
                        break
                except OSError:
                    continue
        return found
    except OSError:
        return []


_holders = port_holders


def is_lock_conflict(exc) -> bool:
    """True when an open failed because another program holds the port's lock."""
    return getattr(exc, "errno", None) in (errno.EAGAIN, errno.EWOULDBLOCK) or "exclusively lock" in str(exc)


def in_use_message(port: str, what: str = "serial port") -> str:
    """"<what> '<port>' is in use by ...": the holders named (or this program itself), and what to do."""
    who = port_holders(port)
    others = [w for w in who if w != THIS_PROGRAM]
    if who and not others:
        return (f"{what} {port!r} is already open in this program: the same port given for two devices "
                f"(the sensor and the stimulator?)")
    return (f"{what} {port!r} is in use by another program" + (f" ({', '.join(others)})" if others else "")
            + ": close it (another alfs, a serial terminal) and try again")


def open_serial(port: str, baudrate: int, timeout_s: float, exclusive: bool = True):
    """Open `port` with serial.serial_for_url.

    Parameters
    ----------
    exclusive : bool
        Lock the port (pyserial ``exclusive=True``: ``flock(LOCK_EX | LOCK_NB)`` on POSIX, where
        the lock is advisory: it stops every program that also locks, e.g. a second alfs; Windows
        opens COM ports exclusively anyway). pyserial's URL handlers (loop://, socket://) ignore it.

    Raises
    ------
    PortInUseError
        Another program holds the port ("in use by another program", named when it can be found).
    LinkError
        The port does not exist (the message lists those that do) or cannot be opened.
    """
    if not is_url(port) and os.name == "posix" and not os.path.exists(port):
        raise LinkError(f"serial port {port!r} does not exist; {describe_available()}")
    kwargs = {"exclusive": True} if exclusive else {}
    try:
        return serial.serial_for_url(port, baudrate=baudrate, timeout=timeout_s, **kwargs)
    except (serial.SerialException, OSError, ValueError) as exc:
        if exclusive and is_lock_conflict(exc):
            raise PortInUseError(in_use_message(port)) from exc
        raise LinkError(f"cannot open serial port {port!r} at {baudrate} baud: {exc}; "
                        f"{describe_available()}") from exc
