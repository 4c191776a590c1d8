"""Execution backends: ``sim`` (PyBullet with physics) and ``ur10`` (ur_rtde).

Backends are looked up by name in :data:`BACKENDS` and imported late, so that
``ur_rtde`` is only needed by whoever uses the real robot.
"""

from __future__ import annotations

BACKENDS = {"sim": "tamp.backends.sim:SimBackend", "ur10": "tamp.backends.ur10:UR10Backend"}
