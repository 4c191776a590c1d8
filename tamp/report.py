"""What a build did: per-block outcomes, errors and timings, as JSON and a table."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path


@dataclass
class SkillOutcome:
    """One skill run: ``name`` in {grasp, transport, place}.

    ``controller``: for ``place``, what placed the block ("scripted", the
    policy file's name such as "place_rect.zip", or "open-loop" on the UR10
    backend); None otherwise.
    """

    name: str
    success: bool
    reason: str = ""
    plan_s: float = 0.0
    exec_s: float = 0.0
    controller: str | None = None


@dataclass
class BlockOutcome:
    """How one block went; errors are against its target pose in the spec."""

    id: str
    success: bool = False
    pos_err_mm: float | None = None
    rot_err_deg: float | None = None
    attempts: int = 0
    reason: str = ""
    skills: list[SkillOutcome] = field(default_factory=list)


@dataclass
class BuildReport:
    """The JSON report of ``python -m tamp.build --report PATH``."""

    spec: str
    backend: str
    order: list[str]
    success: bool = False
    message: str = ""
    blocks: list[BlockOutcome] = field(default_factory=list)
    max_pos_err_mm: float | None = None
    max_rot_err_deg: float | None = None
    max_disturbance_mm: float | None = None
    errors_measured: bool = True
    """False where the backend cannot observe blocks (the real UR10): every ``pos_err_mm`` /
    ``rot_err_deg`` is then None and a block counts as placed when its skills ran without error."""
    plan_time_s: float = 0.0
    exec_time_s: float = 0.0
    wall_s: float = 0.0

    def finish(self) -> None:
        """Fill the summary fields from the blocks."""
        pos = [b.pos_err_mm for b in self.blocks if b.pos_err_mm is not None]
        rot = [b.rot_err_deg for b in self.blocks if b.rot_err_deg is not None]
        self.max_pos_err_mm = max(pos) if pos else None
        self.max_rot_err_deg = max(rot) if rot else None
        self.plan_time_s = sum(s.plan_s for b in self.blocks for s in b.skills)
        self.exec_time_s = sum(s.exec_s for b in self.blocks for s in b.skills)

    def to_dict(self) -> dict:
        return asdict(self)

    def write(self, path: Path) -> None:
        """Write the JSON atomically (a failed write leaves no half file)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(path.suffix + ".tmp")
        tmp.write_text(json.dumps(self.to_dict(), indent=2))
        tmp.replace(path)

    def table(self) -> str:
        """A plain-text summary table, one row per block."""
        head = f"{'block':<14}{'ok':<4}{'pos err mm':>11}{'rot err deg':>12}{'attempts':>9}  reason"
        rows = [head, "-" * len(head)]
        for b in self.blocks:
            pe = "-" if b.pos_err_mm is None else f"{b.pos_err_mm:.2f}"
            re_ = "-" if b.rot_err_deg is None else f"{b.rot_err_deg:.2f}"
            rows.append(f"{b.id:<14}{'yes' if b.success else 'no':<4}{pe:>11}{re_:>12}{b.attempts:>9}  {b.reason}")
        rows.append("-" * len(head))
        status = "success" if self.success else "FAILED"
        rows.append(
            f"{status}: {sum(b.success for b in self.blocks)}/{len(self.order)} blocks, "
            f"plan {self.plan_time_s:.1f} s, execution {self.exec_time_s:.1f} s (simulated/robot time), "
            f"wall {self.wall_s:.1f} s"
        )
        if not self.errors_measured:
            rows.append(
                f"placing errors not measured: the {self.backend} backend cannot observe blocks "
                "(a block counts as placed when its grasp, transport and place ran without error)"
            )
        if self.message:
            rows.append(self.message)
        return "\n".join(rows)
