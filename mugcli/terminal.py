"""The command's terminal: results never depend on it.

`mug` may run with its stderr closed (`2>&-`), on a full disk (`2>/dev/full`) or into a pipe whose reader quit
(`2>&1 | head -1`). guard_streams() makes stdin/stdout/stderr safe first: a closed descriptor 0-2 is reopened on
os.devnull (else the next file opened would take its number, and whatever C libraries print to fd 2 would land in
it), and sys.stdout/sys.stderr become SafeStream wrappers that drop what cannot be written instead of raising, so
the progress bar, the error lines and logging cannot stop a run.

Ctrl-C: quick_exit_on_interrupt() makes SIGINT during start-up (imports, model loading: nothing written yet) print
the one interrupted line and exit 130 at once, instead of a KeyboardInterrupt traceback or an ImportError that an
interrupted onnxruntime import becomes; interrupts_raise() restores KeyboardInterrupt once the job starts, whose
handler keeps the finished results (engine.run_entries).
"""
from __future__ import annotations

import os
import signal
import sys

INTERRUPTED = "error: interrupted; finished results are kept, run the same command again to resume\n"


class SafeStream:
    """A text stream that never raises on write or flush: once writing fails (EPIPE, ENOSPC, closed), what follows is
    dropped. Everything else is the wrapped stream's (None: a stream that writes nowhere)."""

    def __init__(self, stream):
        self._stream = stream
        self.broken = stream is None

    def write(self, text: str) -> int:
        if not self.broken:
            try:
                self._stream.write(text)
            except (OSError, ValueError):
                self._drop()
        return len(text)

    def flush(self) -> None:
        if not self.broken:
            try:
                self._stream.flush()
            except (OSError, ValueError):
                self._drop()

    def _drop(self) -> None:
        """Writing failed: stop trying, and empty the wrapped stream's buffer so that the interpreter's flush at exit
        does not fail on it again."""
        self.broken = True
        buffer = getattr(self._stream, "buffer", None)
        try:  # a buffered stream keeps what it could not write; point its descriptor at nowhere so it can go
            fd = self._stream.fileno()
            null = os.open(os.devnull, os.O_WRONLY)
            os.dup2(null, fd)
            os.close(null)
            if buffer is not None:
                buffer.flush()
        except (OSError, ValueError, AttributeError):
            pass

    def isatty(self) -> bool:
        try:
            return not self.broken and self._stream.isatty()
        except (OSError, ValueError):
            return False

    def fileno(self) -> int:
        if self._stream is None:
            raise OSError("no stream")
        return self._stream.fileno()

    def __getattr__(self, name):
        return getattr(self._stream, name)


def _reopen_closed_fds() -> None:
    for fd in (0, 1, 2):
        try:
            os.fstat(fd)
        except OSError:
            null = os.open(os.devnull, os.O_RDWR)
            if null != fd:
                os.dup2(null, fd)
                os.close(null)


def guard_streams() -> None:
    """Make fds 0-2 and sys.stdout/sys.stderr safe for the rest of the process (idempotent)."""
    _reopen_closed_fds()
    for name in ("stdout", "stderr"):
        stream = getattr(sys, name)
        if not isinstance(stream, SafeStream):
            setattr(sys, name, SafeStream(stream))


def _exit_interrupted(signum, frame) -> None:
    try:
        os.write(2, INTERRUPTED.encode())
    except OSError:
        pass
    os._exit(130)


def quick_exit_on_interrupt() -> None:
    """Ctrl-C exits 130 at once with one line (start-up: nothing is written yet). Only where Python itself handles
    SIGINT (a process started with SIGINT ignored keeps ignoring it)."""
    try:
        if signal.getsignal(signal.SIGINT) is signal.default_int_handler:
            signal.signal(signal.SIGINT, _exit_interrupted)
    except ValueError:  # not the main thread: signals are not ours to set
        pass


def quick_exit_if_command() -> None:
    """quick_exit_on_interrupt() when this process is the `mug` command (called first thing by `import mugcli`, so
    that Ctrl-C during the imports exits 130 too; a library user's process is left alone)."""
    if sys.argv and os.path.basename(sys.argv[0]) in ("mug", "mug.exe"):
        quick_exit_on_interrupt()


def interrupts_raise() -> None:
    """Ctrl-C raises KeyboardInterrupt again (the job's own handling keeps what is finished)."""
    try:
        if signal.getsignal(signal.SIGINT) is _exit_interrupted:
            signal.signal(signal.SIGINT, signal.default_int_handler)
    except ValueError:
        pass


quick_exit_if_command()  # on import: `import mugcli` imports this module first
