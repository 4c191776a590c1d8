"""Run native work that may crash (V-HACD, qhull, PyBullet shape creation) in a child process.

A segfault or an abort in a C extension kills the process it runs in; run in
a child, it becomes an :class:`IsolatedFailure` the caller turns into one line.
The child is forked on Linux and spawned elsewhere; the function and its
arguments must then be picklable (a module-level function).
"""

from __future__ import annotations

import faulthandler
import multiprocessing
import signal
import sys
from collections.abc import Callable
from multiprocessing.connection import Connection
from typing import Any, TypeVar

T = TypeVar("T")

# Fork on Linux: cheap (the child has the imports), and it does not import the caller's main
# script again as spawn and forkserver do (a script without a ``__main__`` guard would break).
# The child only runs the given function; a lock another thread held at the fork can at worst
# make it run out its time.  Elsewhere (macOS, Windows) fork is unsafe or missing: spawn.
_METHOD = "fork" if sys.platform.startswith("linux") else "spawn"


class IsolatedFailure(Exception):
    """The child died (``signal`` set, or a non-zero ``exitcode``) or ran past its time limit (``timed_out``)."""

    def __init__(self, why: str, *, exitcode: int | None = None, timed_out: bool = False) -> None:
        super().__init__(why)
        self.exitcode = exitcode
        self.timed_out = timed_out


def _child(conn: Connection, fn: Callable[..., Any], args: tuple[Any, ...]) -> None:
    faulthandler.disable()  # the parent reports a crash in one line; no C-level dump from here
    try:
        result: tuple[str, Any] = ("ok", fn(*args))
    except ValueError as exc:  # the work's own one-line errors travel back as they are
        result = ("value_error", str(exc))
    except Exception as exc:  # noqa: BLE001 - anything else is reported by type and first line
        lines = str(exc).strip().splitlines()
        result = ("error", f"{type(exc).__name__}: {lines[0][:160]}" if lines else type(exc).__name__)
    conn.send(result)
    conn.close()


def run_isolated(fn: Callable[..., T], *args: Any, timeout_s: float) -> T:
    """``fn(*args)`` in a child process; its result, or its ``ValueError`` raised again here.

    Raises :class:`IsolatedFailure` when the child is killed by a signal
    (``why`` names it, e.g. ``SIGSEGV``), exits without a result, raises
    another exception, or is still running after ``timeout_s`` seconds (it is
    killed then).
    """
    ctx: Any = multiprocessing.get_context(_METHOD)  # typeshed: a BaseContext, which has no Process
    recv, send = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_child, args=(send, fn, args), daemon=True)
    proc.start()
    send.close()
    try:
        if not recv.poll(timeout_s):
            if proc.is_alive():
                proc.kill()
                proc.join(5.0)
                raise IsolatedFailure(f"still running after {timeout_s:g} s", timed_out=True)
        try:
            kind, value = recv.recv()
        except (EOFError, OSError):
            proc.join(5.0)
            raise IsolatedFailure(_death(proc.exitcode), exitcode=proc.exitcode) from None
    finally:
        recv.close()
    proc.join(5.0)
    if kind == "value_error":
        raise ValueError(value)
    if kind == "error":
        raise IsolatedFailure(f"failed ({value})")
    return value  # type: ignore[no-any-return]


def _death(exitcode: int | None) -> str:
    if exitcode is not None and exitcode < 0:
        try:
            name = signal.Signals(-exitcode).name
        except ValueError:
            name = f"signal {-exitcode}"
        return f"crashed ({name})"
    return f"exited with status {exitcode} without a result"
