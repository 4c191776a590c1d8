"""Plan time (and optionally sim build wall time) per block against structure size.

    python benchmarks/scale.py [--sizes 10 25 50 100] [--build-sizes 10] [--json F]

The structures are fields of running-bond walls of rectangular bricks (each
wall 0.4 m long, up to ``--courses`` courses of four full bricks, or three
full bricks closed by two half bricks), filled wall by wall and course by
course until they hold the asked number of blocks.  Prints JSON (and writes
it to ``--json``): for each size the order search's time, its stability
checks and backtracks, plan time per block, and, for the sizes in
``--build-sizes``, the sim build's wall time per block and whether it
succeeded.  Not part of the test suite.
"""

from __future__ import annotations

from typing import Any

BRICK = (0.10, 0.05, 0.05)
HALF = 0.05


def wall_field_spec(n: int, *, courses: int = 4, spacing: float = 0.12, name: str | None = None) -> dict[str, Any]:
    """A spec (as data) of ``n`` blocks: running-bond walls along y, side by side along x."""
    blocks: list[dict[str, Any]] = []
    per_wall = sum(4 if c % 2 == 0 else 5 for c in range(courses))
    n_walls = -(-n // per_wall)
    x0 = -spacing * (n_walls - 1) / 2.0
    for w in range(n_walls):
        x = round(x0 + w * spacing, 4)
        for c in range(courses):
            z = round(0.025 + 0.05 * c, 4)
            if c % 2 == 0:
                row = [("rect", y) for y in (-0.15, -0.05, 0.05, 0.15)]
            else:
                row = [("half", -0.175), ("rect", -0.1), ("rect", 0.0), ("rect", 0.1), ("half", 0.175)]
            for k, (kind, y) in enumerate(row):
                if len(blocks) == n:
                    break
                blocks.append({"id": f"w{w}_c{c}_{k}", "type": kind, "position": [x, y, z], "rotation": [0, 0, 90]})
    return {
        "name": name or f"wall_field_{n}",
        "block_types": {"half": {"box": [HALF, HALF, HALF]}},
        "scene": {"pickup_table": {"center": [0.0, -0.75, 0.0], "size": [0.8, 0.5]}},
        "blocks": blocks,
    }
