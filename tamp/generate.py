"""Random valid, stable structures: a spec nobody tuned, for benchmarking the whole pipeline.

:func:`random_spec` draws a few *motifs* and sets each down at a random
place and yaw on the place table, apart from the others:

``column``
    2-3 bricks stacked, all at the same yaw.
``crossed``
    2-3 bricks stacked, each turned 90 degrees from the one below.
``sl_tower``
    1-3 interlocking SL blocks (each turned 180 degrees and one cube higher,
    as in ``specs/sl_tower.yaml``).
``sl_on_brick``
    one SL block on one brick, or 1-2 SL blocks on a plinth of two bricks
    (as in ``specs/mixed_plinth.yaml``).
``wall``
    a running-bond wall of 2-3 courses of 2-3 bricks with joints of 0-2 mm;
    the even courses are closed by half bricks (0.05 m cubes) at the ends.

The result is a plain spec mapping (what :func:`tamp.spec.parse_spec` takes;
:func:`spec_yaml` writes it as YAML).  Each candidate is checked the way a
user's spec is (the loader: no overlaps, every block supported and within
reach, enough pickup pockets) and settled as a whole in PyBullet
(:func:`tamp.stability.check_stable`); a candidate that fails is drawn
again.  The same seed gives the same spec.

Frames: positions in the place frame (m), yaw in degrees about its z axis.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import yaml

from tamp.errors import SpecError
from tamp.spec import parse_spec
from tamp.stability import check_stable
from tamp.structure import Structure

MOTIFS: tuple[str, ...] = ("column", "crossed", "sl_tower", "sl_on_brick", "wall")
"""The motif kinds :func:`random_spec` draws from."""

BRICK = (0.10, 0.05, 0.05)
HALF = 0.05
SL_STEP = 0.03  # the SL block's cube: each block of a tower is one cube higher
HALF_TYPE = {"box": [HALF, HALF, HALF]}

# (x, y, z) in the motif frame (m), yaw (deg) in the motif frame, type
_Part = tuple[tuple[float, float, float], float, str]


@dataclass(frozen=True)
class Motif:
    """One motif drawn by :func:`random_spec`: its kind, its parts in its own frame and its radius (m)."""

    kind: str
    parts: tuple[_Part, ...]

    @property
    def radius(self) -> float:
        """Radius (m) of a circle about the motif's origin holding its footprint (bounding-box corners)."""
        r = 0.0
        for (x, y, _z), yaw, typ in self.parts:
            hx, hy = {"rect": (0.05, 0.025), "half": (0.025, 0.025), "sl": (0.045, 0.03)}[typ]
            c, s = math.cos(math.radians(yaw)), math.sin(math.radians(yaw))
            for sx, sy in ((1, 1), (1, -1), (-1, 1), (-1, -1)):
                px, py = x + c * sx * hx - s * sy * hy, y + s * sx * hx + c * sy * hy
                r = max(r, math.hypot(px, py))
        return r


def _column(rng: np.random.Generator, crossed: bool) -> Motif:
    n = int(rng.integers(2, 4))
    parts = tuple(((0.0, 0.0, 0.025 + 0.05 * k), 90.0 * (k % 2) if crossed else 0.0, "rect") for k in range(n))
    return Motif("crossed" if crossed else "column", parts)


def _sl_stack(n: int, z0: float, y0: float = 0.0) -> list[_Part]:
    """``n`` interlocking SL blocks, the lowest one's bottom at ``z0`` (as in ``specs/sl_tower.yaml``)."""
    return [((0.0, y0 + (-0.015 if k % 2 == 0 else 0.015), z0 + 0.03 + SL_STEP * k), 180.0 * (k % 2), "sl")
            for k in range(n)]  # fmt: skip


def _sl_tower(rng: np.random.Generator) -> Motif:
    return Motif("sl_tower", tuple(_sl_stack(int(rng.integers(1, 4)), 0.0)))


def _sl_on_brick(rng: np.random.Generator) -> Motif:
    if rng.random() < 0.5:
        # One SL block on one brick, both long axes along x; the SL block's long bottom row
        # and its centre of mass over the brick.
        return Motif("sl_on_brick", (((0.0, 0.0, 0.025), 0.0, "rect"), ((0.0, 0.0, 0.08), 0.0, "sl")))
    plinth: list[_Part] = [((0.0, -0.025, 0.025), 0.0, "rect"), ((0.0, 0.025, 0.025), 0.0, "rect")]
    return Motif("sl_on_brick", tuple(plinth + _sl_stack(int(rng.integers(1, 3)), 0.05)))


def _wall(rng: np.random.Generator) -> Motif:
    """A running bond along the motif's y axis: odd courses ``m`` bricks, even ones ``m - 1`` and two halves."""
    m, courses = int(rng.integers(2, 4)), int(rng.integers(2, 4))
    gap = round(float(rng.uniform(0.0, 0.002)), 4)
    pitch = BRICK[0] + gap
    length = m * BRICK[0] + (m - 1) * gap
    parts: list[_Part] = []
    for c in range(courses):
        z = 0.025 + 0.05 * c
        if c % 2 == 0:
            parts += [((0.0, (i - (m - 1) / 2) * pitch, z), 90.0, "rect") for i in range(m)]
        else:
            parts += [((0.0, (i - (m - 2) / 2) * pitch, z), 90.0, "rect") for i in range(m - 1)]
            end = length / 2 - HALF / 2  # flush with the course below
            parts += [((0.0, -end, z), 90.0, "half"), ((0.0, end, z), 90.0, "half")]
    return Motif("wall", tuple(parts))


def draw_motif(rng: np.random.Generator, kind: str) -> Motif:
    """One motif of ``kind`` (one of :data:`MOTIFS`) with its sizes drawn from ``rng``."""
    if kind in ("column", "crossed"):
        return _column(rng, kind == "crossed")
    makers = {"sl_tower": _sl_tower, "sl_on_brick": _sl_on_brick, "wall": _wall}
    if kind not in makers:
        raise ValueError(f"unknown motif {kind!r}; one of {', '.join(MOTIFS)}")
    return makers[kind](rng)


def _layout(
    rng: np.random.Generator, motifs: Sequence[Motif], *, half_extent: tuple[float, float], min_gap: float
) -> list[tuple[float, float, float]] | None:
    """Random (x, y, yaw deg) for each motif, their footprint circles ``min_gap`` apart; None if none fits."""
    placed: list[tuple[float, float, float]] = []
    for mo in motifs:
        if mo.radius > min(half_extent):
            return None
        for _ in range(200):
            x = float(rng.uniform(-half_extent[0] + mo.radius, half_extent[0] - mo.radius))
            y = float(rng.uniform(-half_extent[1] + mo.radius, half_extent[1] - mo.radius))
            if all(math.hypot(x - px, y - py) >= mo.radius + other.radius + min_gap
                   for (px, py, _), other in zip(placed, motifs, strict=False)):  # fmt: skip
                placed.append((x, y, float(rng.uniform(0.0, 360.0))))
                break
        else:
            return None
    return placed


def _blocks(motifs: Sequence[Motif], poses: Sequence[tuple[float, float, float]]) -> list[dict[str, Any]]:
    out: list[dict[str, Any]] = []
    for k, (mo, (x0, y0, yaw0)) in enumerate(zip(motifs, poses, strict=True)):
        c, s = math.cos(math.radians(yaw0)), math.sin(math.radians(yaw0))
        for j, ((x, y, z), yaw, typ) in enumerate(mo.parts):
            out.append({
                "id": f"m{k}_{mo.kind}_{j}",
                "type": typ,
                "position": [round(x0 + c * x - s * y, 5), round(y0 + s * x + c * y, 5), round(z, 5)],
                "rotation": [0, 0, round((yaw0 + yaw) % 360.0, 3)],
            })  # fmt: skip
    return out


def random_spec(
    seed: int,
    *,
    max_blocks: int = 10,
    max_motifs: int = 3,
    kinds: Sequence[str] = MOTIFS,
    half_extent: tuple[float, float] = (0.2, 0.3),
    min_gap: float = 0.03,
    settle_s: float = 1.0,
    max_tries: int = 200,
) -> dict[str, Any]:
    """A random valid, stable structure as a spec mapping (see the module docstring).

    ``max_blocks``: most blocks in all (the default scene has 24 pickup
    pockets); ``max_motifs``: most motifs (1 to this many are drawn);
    ``kinds``: the motif kinds to draw from; ``half_extent`` (m): the motifs'
    footprints stay within +-x, +-y of the place frame's origin;
    ``min_gap`` (m): least distance between two motifs' footprint circles;
    ``settle_s``: simulated seconds the whole structure must stand.  Raises
    ``ValueError`` for an unknown kind and ``RuntimeError`` when no
    candidate passes in ``max_tries`` draws.
    """
    for kind in kinds:
        if kind not in MOTIFS:
            raise ValueError(f"unknown motif {kind!r}; one of {', '.join(MOTIFS)}")
    rng = np.random.default_rng(seed)
    for _ in range(max_tries):
        n = int(rng.integers(1, max_motifs + 1))
        motifs = [draw_motif(rng, str(rng.choice(list(kinds)))) for _ in range(n)]
        while motifs and sum(len(m.parts) for m in motifs) > max_blocks:
            motifs.pop()
        if not motifs:
            continue
        poses = _layout(rng, motifs, half_extent=half_extent, min_gap=min_gap)
        if poses is None:
            continue
        spec: dict[str, Any] = {
            "name": f"random_{seed}",
            "description": "random structure: " + ", ".join(m.kind for m in motifs) + f" (tamp.generate, seed {seed})",
            "blocks": _blocks(motifs, poses),
        }
        if any(b["type"] == "half" for b in spec["blocks"]):
            spec["block_types"] = {"half": dict(HALF_TYPE)}
        try:
            structure = parse_spec(spec, source=f"<random structure {seed}>")
        except SpecError:
            continue  # e.g. out of reach: draw again
        if stands(structure, settle_s=settle_s):
            return spec
    raise RuntimeError(f"no valid, stable random structure in {max_tries} draws (seed {seed})")


def stands(structure: Structure, *, settle_s: float = 1.0) -> bool:
    """Whether the whole structure stands for ``settle_s`` simulated seconds (no block moves > 1 mm / 1 deg)."""
    return check_stable(structure, [b.id for b in structure.blocks], settle_s=settle_s).stable


def spec_yaml(spec: dict[str, Any]) -> str:
    """The spec mapping as YAML text that :func:`tamp.spec.parse_spec` reads back."""
    return yaml.safe_dump(spec, sort_keys=False, default_flow_style=None)
