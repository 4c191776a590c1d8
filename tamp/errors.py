"""One place for the library's exceptions.

Every error a user can cause or act on derives from :class:`TampError`.  The
CLI turns a ``TampError`` into one line on stderr and exit status 2.
"""

from __future__ import annotations

import difflib
from collections.abc import Iterable


class TampError(Exception):
    """Root of all errors raised by this library for a user to act on."""


class SpecError(TampError):
    """A structure spec (YAML) is invalid; the message names file and field."""


class PlanningError(TampError):
    """No plan could be found (motion, order, grasp); the message says why."""


class OrderError(PlanningError):
    """No construction order keeps every intermediate structure stable."""


class RegraspError(PlanningError, SpecError):
    """A block waits in its pocket on another face than it stands on at its target and no regrasp sequence
    re-orients it (:mod:`skills.regrasp`); both a ``PlanningError`` and a ``SpecError`` (the spec as written
    cannot be built), like :class:`tamp.order.UnbuildableError`.  The message names the block."""


class BackendError(TampError):
    """A backend (simulator or robot) failed or refused a command."""


class ConnectionFailed(BackendError):
    """The robot or a device could not be reached."""


class RobotStopped(BackendError):
    """The robot stopped during execution (protective or emergency stop, ...)."""


class TrajectoryRejected(BackendError):
    """A trajectory failed validation before anything was sent to the robot."""


class BuildStopped(TampError):
    """A build stopped before its end by a fault or the operator; ``report`` is the partial report.

    ``block`` and ``skill`` say what was running, ``fault`` what stopped it,
    ``exit_status`` what the CLI exits with (2 for a fault, 130 for Ctrl-C,
    143 for SIGTERM).
    """

    def __init__(self, message: str, *, report: object, block: str | None, skill: str | None, fault: str,
                 exit_status: int = 2) -> None:  # fmt: skip
        super().__init__(message)
        self.report = report
        self.block = block
        self.skill = skill
        self.fault = fault
        self.exit_status = exit_status


class Interrupted(TampError):
    """The operator stopped the program (Ctrl-C, SIGTERM); ``exit_status`` 130 or 143."""

    def __init__(self, message: str, exit_status: int = 130) -> None:
        super().__init__(message)
        self.exit_status = exit_status


class NotSupported(BackendError):
    """The backend lacks a feature that the caller asked for."""


def did_you_mean(name: str, choices: Iterable[str]) -> str:
    """Return ``" (did you mean 'x'?)"`` for the closest choice, or ``""``."""
    match = difflib.get_close_matches(name, list(choices), n=1, cutoff=0.6)
    return f" (did you mean '{match[0]}'?)" if match else ""
