"""tamp: task and motion planning for robotic architectural assembly.

A structure spec (YAML) compiles into a dependency graph of block-add steps,
ordered so that every intermediate structure stands; each step expands into
grasp, transport and place skills executed on a backend (PyBullet or a UR10).
"""

import robots  # noqa: F401 - PyBullet is imported quietly there, before any module below imports it

__version__ = "0.1.0"
