"""Backends by name: what ``--backend NAME`` opens.

:data:`BACKENDS` maps a name to a function ``(structure, args) -> Backend``
that opens that backend for a structure from the parsed command line
(``args``: the flags of ``python -m tamp.build``, e.g. ``--gui`` for ``sim``
and the robot connection flags of :func:`tamp.backends.ur10_config.add_ur10_arguments`
for ``ur10``).  A new backend is one more entry.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from typing import Any

from tamp.backends.base import Backend
from tamp.backends.sim import SimBackend
from tamp.backends.ur10 import open_ur10_backend
from tamp.backends.ur10_config import planning_gripper
from tamp.errors import TampError, did_you_mean
from tamp.sim_scene import build_sim_scene
from tamp.structure import Structure

Opener = Callable[[Any, argparse.Namespace], Backend]


def _open_sim(structure: Structure, args: argparse.Namespace) -> Backend:
    """The PyBullet backend with ``structure``'s tables, pockets and blocks (``--gui`` shows it), and the
    gripper ``--gripper-driver`` names (default ``rh_p12_rn``)."""
    return SimBackend(
        gui=bool(getattr(args, "gui", False)),
        scene_builder=lambda client: build_sim_scene(client, structure),
        gripper=planning_gripper(args),
    )


def _open_ur10(structure: Structure, args: argparse.Namespace) -> Backend:
    """A UR10 through ``ur_rtde``, connected from the robot config and the connection flags."""
    return open_ur10_backend(args)


BACKENDS: dict[str, Opener] = {"sim": _open_sim, "ur10": _open_ur10}
"""Backend name -> opener."""


def open_backend(name: str, structure: Structure, args: argparse.Namespace) -> Backend:
    """Open the backend called ``name`` for ``structure``; a ``TampError`` naming the known ones otherwise."""
    try:
        opener = BACKENDS[name]
    except KeyError:
        raise TampError(
            f"unknown backend {name!r}{did_you_mean(name, BACKENDS)}; known: {', '.join(BACKENDS)}"
        ) from None
    return opener(structure, args)
