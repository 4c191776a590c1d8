"""``python -m tamp.backends.ur10``: connect, print the state, disconnect (a connection check)."""

from __future__ import annotations

import argparse
import sys
from typing import TYPE_CHECKING

import numpy as np

from tamp.backends.ur10_config import (  # re-exported (see __all__): the CLI imports them from here
    add_ur10_arguments,
)

if TYPE_CHECKING:  # a type only (the planning world is built on the scene, not on backends)
    pass
from tamp.backends.ur10.backend import open_ur10_backend
from tamp.errors import (
    TampError,
)


def main(argv: list[str] | None = None) -> int:
    """``python -m tamp.backends.ur10``: connect, print the state, disconnect (a connection check)."""
    parser = add_ur10_arguments(argparse.ArgumentParser(prog="python -m tamp.backends.ur10", description=main.__doc__))
    args = parser.parse_args(argv)
    try:
        with open_ur10_backend(args) as b:
            q = b.joint_positions()
            print(f"connected to {b.host}: q = {np.array2string(q, precision=4)} rad")
            if b.gripper is not None:
                print(f"gripper {b.gripper.name}: {b.gripper.width() * 1000:.1f} mm")
    except TampError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
