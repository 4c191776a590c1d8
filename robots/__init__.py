"""Robot and gripper models (URDF data with provenance), kinematics, and a
UR controller emulator (``robots.ursim``)."""

from __future__ import annotations


def _import_pybullet_quietly() -> None:
    """Import PyBullet once with the process's stderr pointed at /dev/null.

    PyBullet's C extension prints "pybullet build time: ..." on stderr when it
    is first imported, into every command's output (a one-line error became
    two); imported once here, later ``import pybullet`` statements print nothing.
    """
    import os
    import sys

    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError):  # no real stderr (embedded interpreters): import it as it is
        import pybullet  # noqa: F401

        return
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 2)
            import pybullet  # noqa: F401
    finally:
        os.dup2(saved, 2)
        os.close(saved)


_import_pybullet_quietly()
