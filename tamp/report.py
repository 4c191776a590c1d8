"""What a build did: per-block outcomes, errors and timings, as JSON and a table.

The JSON report (``python -m tamp.build --report PATH``), format version
:data:`REPORT_VERSION`:

Top level
    ``report_version`` (int), ``spec``, ``backend``, ``place_policy`` (the
    placing controller asked for), ``planner`` (the transport's search
    algorithm, ``--planner``), ``uncertainty`` (the preset of the simulated
    cell's errors, ``none`` for an exact cell), ``place_estimator`` (what the
    placing controller read, ``--place-estimator``: ``none``, the raw readings,
    unless asked; a learned policy's own is not looked up), ``order`` (block ids),
    ``success`` (every block placed within tolerance and none disturbed by
    more than :data:`DISTURBED_MM` after its placement, the build not
    stopped), ``message`` (why it stopped, empty otherwise),
    ``blocks_failed`` (blocks not placed or outside tolerance, at placement
    or at the end), ``blocks_disturbed`` (placed blocks that moved more than
    :data:`DISTURBED_MM` after their own placement, not into their seats),
    ``blocks_settled`` (those that moved more than that into their seats), ``collapsed`` (some
    placed block ended more than :data:`COLLAPSED_MM` from its target),
    ``max_pos_err_mm`` / ``max_rot_err_deg`` (worst error at the end),
    ``max_disturbance_mm`` (the largest movement of any placed block after its
    own placement; no block is left out), ``errors_measured`` (false where the
    backend cannot observe blocks: every error field is then null),
    ``plan_time_s``, ``exec_time_s`` (simulated or robot time), ``wall_s``,
    ``stopped`` (null, or where a fault or the operator stopped the build:
    ``block``, ``skill``, ``fault``, ``fault_type``, ``q`` the arm's joints in
    rad, ``exit_status``), ``check_stop`` (null, or where the check after each
    placement stopped the build -- a block outside tolerance or moved more
    than :data:`DISTURBED_MM` that could not be repaired, or on a backend
    that cannot see blocks a placement that failed or felt wrong: ``block``
    (the wrong block), ``placing`` (the block whose placement was checked),
    ``pos_err_mm`` / ``rot_err_deg`` (its deviation from its target, null
    where nothing is measured), ``moved_mm`` (how far it moved since its
    own placement, null for the block just placed), ``repairs`` (re-placements
    tried), ``reason``).

Per block (``blocks``)
    ``id``, ``success``, ``attempts``, ``reason``; ``pos_err_mm_at_place`` /
    ``rot_err_deg_at_place`` (right after its own placement),
    ``pos_err_mm`` / ``rot_err_deg`` (at the end of the build),
    ``moved_after_place_mm`` (the largest displacement of a corner of its
    bounding box between its placement and the end), ``disturbed``
    (moved more than :data:`DISTURBED_MM`, and not ``settled``), ``settled`` (moved more than that, but
    into its seat: every bounding-box corner now at most as far from its target as the farthest one
    was at placement, and within tolerance; a later block pressing a tilted one flat), ``repairs`` (times it was picked
    up again and re-placed by the check after a placement) and
    ``repair_reasons`` (why, one per repair); ``regrasps``: one entry per
    put-down in the regrasp area (:mod:`skills.regrasp`: ``rest`` the face it
    was put down on, ``rest_rpy_deg``, ``grasp_approach`` / ``grasp_closing``
    of the grasp that put it there, ``at`` the planned and ``observed_at``
    the observed position, m world, ``rot_err_deg`` against the planned pose
    where measured), empty for a block grasped directly; ``skills``: one entry
    per skill run (``name`` in grasp, transport, put_down, place; ``success``,
    ``reason``, ``plan_s``, ``exec_s``, ``controller`` for place; for transport
    ``planner``, the search algorithm it was given, and ``solved_by``: ``direct``
    (the straight line), ``via`` (straight lines through via points) or the
    algorithm's name where the search ran).  Errors are of the block frame against its
    target pose in the spec (mm, degrees); null for a block that was never
    placed or where nothing is measured.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

REPORT_VERSION = 5
"""Version of the JSON format; 2 added the at-placement errors, the disturbance of every block,
``blocks_failed``, ``blocks_disturbed`` and ``collapsed``; 3 added ``check_stop`` and the blocks'
``repairs`` and ``repair_reasons``; 4 added ``planner``, the transport skills' ``planner`` and
``solved_by``, the blocks' ``regrasps`` and the ``put_down`` skill; 5 added the blocks' ``settled`` and
``blocks_settled`` (a block moved into its seat by a later one is no longer disturbed)."""
DISTURBED_MM = 1.0
"""A placed block that moves more than this (mm) after its own placement is disturbed (unless it moved into
its seat: settled, see the module docstring)."""
COLLAPSED_MM = 20.0
"""A placed block that ends more than this (mm) from its target means the structure collapsed."""


@dataclass
class SkillOutcome:
    """One skill run: ``name`` in {grasp, transport, put_down, place}.

    ``controller``: for ``place``, what placed the block ("scripted", the
    policy file's name such as "place_rect.pt", or "open-loop" on the UR10
    backend); None otherwise.  ``planner`` and ``solved_by``: for
    ``transport``, the search algorithm it was given and what found its
    path (``direct``, ``via`` or the algorithm); None otherwise.
    """

    name: str
    success: bool
    reason: str = ""
    plan_s: float = 0.0
    exec_s: float = 0.0
    controller: str | None = None
    planner: str | None = None
    solved_by: str | None = None


@dataclass
class BlockOutcome:
    """How one block went; errors are against its target pose in the spec (see the module docstring)."""

    id: str
    success: bool = False
    pos_err_mm: float | None = None
    rot_err_deg: float | None = None
    attempts: int = 0
    reason: str = ""
    skills: list[SkillOutcome] = field(default_factory=list)
    pos_err_mm_at_place: float | None = None
    rot_err_deg_at_place: float | None = None
    moved_after_place_mm: float | None = None
    disturbed: bool = False
    settled: bool = False
    repairs: int = 0
    repair_reasons: list[str] = field(default_factory=list)
    regrasps: list[dict[str, Any]] = field(default_factory=list)


@dataclass
class BuildReport:
    """The JSON report of ``python -m tamp.build --report PATH`` (format: the module docstring)."""

    spec: str
    backend: str
    order: list[str]
    success: bool = False
    message: str = ""
    blocks: list[BlockOutcome] = field(default_factory=list)
    max_pos_err_mm: float | None = None
    max_rot_err_deg: float | None = None
    max_disturbance_mm: float | None = None
    blocks_failed: int = 0
    blocks_disturbed: int = 0
    blocks_settled: int = 0
    collapsed: bool = False
    errors_measured: bool = True
    """False where the backend cannot observe blocks (the real UR10): every error field is then None
    and a block counts as placed when its skills ran without error."""
    plan_time_s: float = 0.0
    exec_time_s: float = 0.0
    wall_s: float = 0.0
    report_version: int = REPORT_VERSION
    place_policy: str = "scripted"
    planner: str = "rrt_connect"
    uncertainty: str = "none"
    place_estimator: str = "none"
    stopped: dict[str, Any] | None = None
    """Where a build stopped early: ``block``, ``skill``, ``fault``, ``fault_type``, ``q`` (rad or null),
    ``exit_status``; None for a build that ran to its end."""
    check_stop: dict[str, Any] | None = None
    """Where the check after a placement stopped the build (see the module docstring); None otherwise."""

    def finish(self) -> None:
        """Fill the summary fields from the blocks; ``success`` is false for any failed or disturbed block."""
        pos = [b.pos_err_mm for b in self.blocks if b.pos_err_mm is not None]
        rot = [b.rot_err_deg for b in self.blocks if b.rot_err_deg is not None]
        moved = [b.moved_after_place_mm for b in self.blocks if b.moved_after_place_mm is not None]
        self.max_pos_err_mm = max(pos) if pos else None
        self.max_rot_err_deg = max(rot) if rot else None
        self.max_disturbance_mm = max(moved) if moved else (0.0 if self.errors_measured and pos else None)
        self.plan_time_s = sum(s.plan_s for b in self.blocks for s in b.skills)
        self.exec_time_s = sum(s.exec_s for b in self.blocks for s in b.skills)
        not_reached = len(self.order) - len(self.blocks)
        self.blocks_failed = sum(not b.success for b in self.blocks) + not_reached
        self.blocks_disturbed = sum(b.disturbed for b in self.blocks)
        self.blocks_settled = sum(b.settled for b in self.blocks)
        self.collapsed = any(e > COLLAPSED_MM for e in pos)
        self.success = (self.blocks_failed == 0 and self.blocks_disturbed == 0 and not self.message
                        and self.check_stop is None)  # fmt: skip

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def write(self, path: Path) -> None:
        """Write the JSON atomically (a failed write leaves no half file)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(path.suffix + ".tmp")
        tmp.write_text(json.dumps(self.to_dict(), indent=2))
        tmp.replace(path)

    def table(self) -> str:
        """A plain-text summary table, one row per block; disturbed blocks are marked."""

        def num(v: float | None) -> str:
            return "-" if v is None else f"{v:.2f}"

        head = (f"{'block':<14}{'ok':<4}{'placed mm':>10}{'end mm':>9}{'end deg':>9}{'moved mm':>10}"
                f"{'attempts':>9}  reason")  # fmt: skip
        rows = [head, "-" * len(head)]
        for b in self.blocks:
            moved = num(b.moved_after_place_mm) + ("*" if b.disturbed else "~" if b.settled else " ")
            turned = (
                "regrasped via " + ", ".join(f"its {r['rest']} face" for r in b.regrasps) + ("; " if b.reason else "")
                if b.regrasps
                else ""
            )
            rows.append(
                f"{b.id:<14}{'yes' if b.success else 'no':<4}{num(b.pos_err_mm_at_place):>10}{num(b.pos_err_mm):>9}"
                f"{num(b.rot_err_deg):>9}{moved:>10}{b.attempts:>9}  {turned}{b.reason}"
            )
        rows.append("-" * len(head))
        status = "success" if self.success else "FAILED"
        if self.uncertainty != "none":
            status += f" (uncertainty {self.uncertainty})"
        placed = sum(b.success for b in self.blocks)
        rows.append(
            f"{status}: {placed}/{len(self.order)} blocks, plan {self.plan_time_s:.1f} s, "
            f"execution {self.exec_time_s:.1f} s (simulated/robot time), wall {self.wall_s:.1f} s"
        )
        if self.errors_measured:
            rows.append(
                f"{self.blocks_failed} failed, {self.blocks_disturbed} disturbed (* moved > {DISTURBED_MM:g} mm after "
                f"placement)"
                + (f", {self.blocks_settled} settled (~ moved as far, into its seat)" if self.blocks_settled else "")
                + f", largest movement {num(self.max_disturbance_mm)} mm"
                + (f"; COLLAPSED (a block ended > {COLLAPSED_MM:g} mm off)" if self.collapsed else "")
            )
        else:
            rows.append(
                f"placing errors not measured: the {self.backend} backend cannot observe blocks "
                "(a block counts as placed when its grasp, transport and place ran without error)"
            )
        if self.message:
            rows.append(self.message)
        return "\n".join(rows)
