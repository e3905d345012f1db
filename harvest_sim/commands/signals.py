"""SIGTERM handled like Ctrl-C: what ``timeout``, Slurm, systemd and ``docker stop`` send.

While :func:`terminate_as_interrupt` is active, SIGTERM raises :class:`Terminated` (a
:class:`KeyboardInterrupt`) in the main thread, so every command's Ctrl-C path runs: the report
says ``"interrupted"``, what ran is written, workers are stopped, and the command exits
128 + 15 = 143. A second SIGTERM while that cleanup runs is ignored (Slurm and ``docker stop``
follow with SIGKILL after their grace period anyway), and :func:`shield` ignores it for cleanup
that started without one.
"""

from __future__ import annotations

import contextlib
import signal
from collections.abc import Iterator
from typing import Any

#: Exit status of a command stopped by SIGTERM (the shell's 128 + signal number).
EXIT_TERMINATED = 128 + signal.SIGTERM


class Terminated(KeyboardInterrupt):
    """The process received SIGTERM; handled wherever Ctrl-C is."""

    exit_status = EXIT_TERMINATED

    def __init__(self, signum: int = signal.SIGTERM) -> None:
        super().__init__(f"terminated by {signal.Signals(signum).name}")
        self.signum = signum


_active = False


def _ignore(signum: int, frame: Any) -> None:
    """A Python-level no-op (not SIG_IGN, which children started with exec would inherit)."""


def _raise_terminated(signum: int, frame: Any) -> None:
    signal.signal(signum, _ignore)  # the cleanup that follows must not be cut short
    raise Terminated(signum)


@contextlib.contextmanager
def terminate_as_interrupt() -> Iterator[None]:
    """Inside, SIGTERM raises :class:`Terminated`; the previous handler is restored after."""
    global _active
    try:
        previous = signal.signal(signal.SIGTERM, _raise_terminated)
    except ValueError:  # not the main thread: signals cannot be handled here
        yield
        return
    _active = True
    try:
        yield
    finally:
        _active = False
        signal.signal(signal.SIGTERM, previous)


def shield() -> None:
    """From now on (until :func:`terminate_as_interrupt` ends) SIGTERM is ignored: call it at
    the start of cleanup that must finish, e.g. writing a run's final report."""
    if _active:
        signal.signal(signal.SIGTERM, _ignore)


def rearm() -> None:
    """Undo :func:`shield`: SIGTERM raises :class:`Terminated` again (for a long step after the
    cleanup, e.g. rendering a run's video, that a second signal may cut short)."""
    if _active:
        signal.signal(signal.SIGTERM, _raise_terminated)


def exit_status(exc: BaseException, interrupted: int = 130) -> int:
    """The exit status of an interrupted command: 143 for SIGTERM, ``interrupted`` for Ctrl-C."""
    return int(getattr(exc, "exit_status", interrupted))
