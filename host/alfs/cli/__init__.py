"""The `alfs` command: one subcommand per module `alfs/cli/cmd_*.py`.

Each such module defines `register(subparsers)`, which adds its subparser and sets
`func` (called with the parsed args, returns an exit code). Adding a command means adding
a module; nothing here has to change. Numeric options use the types of `alfs.cli.options`.

Errors end in one line on stderr, never a traceback for an ordinary mistake (`main`):

=====  ======================================================================================
exit   meaning
=====  ======================================================================================
0      done
1      unexpected internal error (a bug): one line, and "run with -vv for the traceback"
2      an ordinary error: bad argument or file (`alfs.errors.AlfsError`), a file or folder that
       cannot be read or written (OSError), a file that is not UTF-8 text
3      stopped (`alfs stim-check`; `alfs session` ended by a fault: docs/cli.md)
4      a check ran and found problems (`alfs check-sensor`: listed above it)
130    interrupted (Ctrl-C), also while the command is still loading
141    standard output closed by its reader (``| head``): the command stopped writing, quietly
       (128 + SIGPIPE, what a shell shows for a program a closed pipe ended); what it had saved
       is kept. A command that must finish its job whatever its output (`alfs calibrate`)
       carries on instead, and ends as it would have (`echo_tolerant`)
=====  ======================================================================================
"""
import argparse
import errno
import importlib
import logging
import os
import pkgutil
import select
import sys
import traceback

from alfs import __version__
from alfs.errors import AlfsError

log = logging.getLogger(__name__)

EXIT_OK, EXIT_BUG, EXIT_ERROR, EXIT_INTERRUPTED = 0, 1, 2, 130
EXIT_CHECK_FAILED = 4
"""`alfs check-sensor`: the checks ran and something did not pass (distinct from 1, a bug, and 2, an error)."""
EXIT_OUTPUT_CLOSED = 141
"""Standard output was closed by its reader (128 + SIGPIPE, 13)."""

_VERBOSE_HELP = "more log output (-vv for debug and tracebacks); also accepted after the subcommand"


def build_parser():
    parser = argparse.ArgumentParser(
        prog="alfs", description="ALFS-FES host: pushrim force sensor link, calibration, signals, model and control.")
    parser.add_argument("--version", action="version", version=f"alfs {__version__}")
    parser.add_argument("-v", "--verbose", action="count", default=0, help=_VERBOSE_HELP)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for info in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name):
        if info.name.startswith("cmd_"):
            importlib.import_module(f"{__name__}.{info.name}").register(sub)
    # `alfs stream -v ...` as well as `alfs -v stream ...` (the two counts add up)
    for subparser in sub.choices.values():
        subparser.add_argument("-v", "--verbose", action="count", default=0, dest="verbose_after_command",
                               help=_VERBOSE_HELP)
    return parser


# -- one-line errors ----------------------------------------------------------------------------
_ERRNO_EXPECTED = {
    errno.ENOENT: "no such file or folder",
    errno.EACCES: "permission denied: expected a path you can read or write",
    errno.EPERM: "operation not permitted: expected a path you can read or write",
    errno.EISDIR: "is a folder, expected a file",
    errno.ENOTDIR: "a part of the path is a file, expected a folder",
    errno.EEXIST: "already exists (as a file?), expected a folder or a new name",
    errno.ENOSPC: "no space left on the device",
    errno.EROFS: "read-only file system: expected a writable place",
    errno.ENAMETOOLONG: "the name is too long",
}

_PATH_LOCALS = ("path", "filename", "fname", "file", "fn", "src", "source", "out")


def _path_in_traceback(exc):
    """The file a decoding error was reading: the innermost frame's path-like local that names an
    existing file (``path`` in our readers, ``fname`` in numpy's), or None."""
    tb = exc.__traceback__
    frames = []
    while tb is not None:
        frames.append(tb.tb_frame)
        tb = tb.tb_next
    def is_file(value):
        try:
            return isinstance(value, (str, os.PathLike)) and os.path.isfile(value)
        except (TypeError, ValueError, OSError):
            return False

    for frame in reversed(frames):
        named = [frame.f_locals.get(name) for name in _PATH_LOCALS]
        paths = [v for v in frame.f_locals.values() if isinstance(v, os.PathLike)]  # e.g. pathlib's `self`
        for value in named + paths:
            if is_file(value):
                return os.fspath(value)
    return None


def describe_os_error(exc: OSError) -> str:
    """One line for an OSError: the path(s), what went wrong and what was expected."""
    expected = _ERRNO_EXPECTED.get(exc.errno) or exc.strerror or str(exc)
    paths = [p for p in (exc.filename, exc.filename2) if p is not None]
    where = " -> ".join(os.fspath(p) if isinstance(p, os.PathLike) else str(p) for p in paths)
    if not where:
        return f"{exc.strerror or exc}"
    if exc.strerror and expected != exc.strerror:
        return f"{where}: {exc.strerror} ({expected})"
    return f"{where}: {expected}"


def describe_decode_error(exc: UnicodeError) -> str:
    """One line for a text decoding error, naming the file when it can be found."""
    path = _path_in_traceback(exc)
    where = f"{path}: " if path else "a file given to this command: "
    detail = ""
    if isinstance(exc, UnicodeDecodeError):
        bad = exc.object[exc.start:exc.start + 1]
        detail = f" (byte 0x{bad.hex()} at offset {exc.start} is not valid {exc.encoding})"
    return (f"{where}not UTF-8 text{detail}; expected a UTF-8 text file (in a spreadsheet: "
            f"save as 'CSV UTF-8')")


# -- standard output closed by its reader (`alfs check-sensor | head -1`) ---------------------------
_silenced = {"fd": None}


def stdout_closed() -> bool:
    """True when standard output is a pipe or terminal whose other end has gone (poll: POLLERR/POLLHUP),
    or was found so before (`silence_stdout`)."""
    if _silenced["fd"] is not None:
        return True
    try:
        fd = sys.stdout.fileno()
    except (AttributeError, ValueError, OSError):     # replaced by a stream without a descriptor
        return False
    try:
        poller = select.poll()
        poller.register(fd, select.POLLOUT)
        return any(ev & (select.POLLERR | select.POLLHUP) for _, ev in poller.poll(0))
    except (OSError, ValueError):
        return False


def silence_stdout() -> None:
    """Point standard output at /dev/null, so nothing written later (nor the interpreter's final flush)
    fails on the closed pipe."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        fd = sys.stdout.fileno()
        os.dup2(devnull, fd)
        os.close(devnull)
        _silenced["fd"] = fd
    except (AttributeError, ValueError, OSError):
        pass


def echo_tolerant(*values, **kwargs) -> None:
    """`print` for a command that must finish its job whatever happens to its output: once standard
    output is closed by its reader, the rest goes to /dev/null and the command carries on (flushes
    each line, so the closed pipe is seen at once)."""
    try:
        print(*values, **kwargs)
        (kwargs.get("file") or sys.stdout).flush()
    except BrokenPipeError:
        if kwargs.get("file") not in (None, sys.stdout) or not stdout_closed():
            raise
        silence_stdout()


def main(argv=None):
    """Run `alfs` with `argv` (default sys.argv[1:]); returns the exit code (table above)."""
    _silenced["fd"] = None
    try:
        return _main(argv)
    except KeyboardInterrupt:      # Ctrl-C before the command's own handler (while modules load)
        print("alfs: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


def _main(argv):
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as exc:  # --help, --version, or a bad argument (argparse printed why)
        return exc.code if isinstance(exc.code, int) else EXIT_ERROR
    verbose = args.verbose + getattr(args, "verbose_after_command", 0)
    level = [logging.WARNING, logging.INFO, logging.DEBUG][min(verbose, 2)]
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    logging.getLogger().setLevel(level)  # also when a handler was installed before (embedding, tests)
    name = f"alfs {args.command}"

    def fail(text, code=EXIT_ERROR):
        print(f"{name}: error: {text}", file=sys.stderr)
        if verbose >= 2:
            traceback.print_exc(file=sys.stderr)
        return code

    try:
        code = int(args.func(args) or 0)
        sys.stdout.flush()         # here, not at interpreter exit: a closed pipe is seen below
        return code
    except AlfsError as exc:
        return fail(str(exc))
    except KeyboardInterrupt:
        print(f"{name}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except UnicodeError as exc:
        return fail(describe_decode_error(exc))
    except BrokenPipeError as exc:
        if not stdout_closed():    # another pipe or socket (a simulator's): an ordinary error
            return fail(describe_os_error(exc))
        silence_stdout()
        log.info("%s: standard output closed by its reader; stopped", name)
        return EXIT_OUTPUT_CLOSED
    except OSError as exc:
        return fail(describe_os_error(exc))
    except Exception as exc:  # a bug: one line, the traceback on request
        where = ""
        tb = traceback.extract_tb(exc.__traceback__)
        if tb:
            where = f" at {os.path.basename(tb[-1].filename)}:{tb[-1].lineno}"
        hint = "" if verbose >= 2 else "; run with -vv for the traceback"
        return fail(f"unexpected {type(exc).__name__}{where}: {exc}{hint} (this is a bug in alfs: "
                    f"please report it)", EXIT_BUG)


if __name__ == "__main__":
    sys.exit(main())
