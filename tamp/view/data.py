"""What the viewer shows, read from a plan, a build report or a replay file, or gathered live from a build.

No browser and no viser here: :class:`ViewData` is plain data, :func:`load`
reads any of the three files into it, and :class:`Tracker` turns the events
of :func:`tamp.pipeline.build` (``BuildOptions.on_event``) into it as a build
runs.  :meth:`ViewData.replay_dict` is the replay file
(:data:`REPLAY_VERSION`): the spec, the order, per step what the arm did
(the joint path of each skill) and where the blocks were seen afterwards,
and the build report.

Frames: world = robot base frame.  Units: metres, radians, seconds.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from skills.motion import Trajectory
from tamp.errors import SpecError, TampError
from tamp.pipeline import BuildEvent
from tamp.report import BlockOutcome, BuildReport
from tamp.spec import load_spec
from tamp.structure import Structure

REPLAY_VERSION = 1
"""Version of the replay file's format (``replay_version`` at its top)."""
MAX_SAMPLES = 120
"""A skill's joint path is kept at most this many samples long in a replay (its ends always kept)."""


@dataclass
class Segment:
    """One executed trajectory of a skill: times ``t`` (N,) s and joints ``q`` (N, 6) rad."""

    skill: str
    t: np.ndarray
    q: np.ndarray

    @staticmethod
    def of(skill: str, traj: Trajectory) -> Segment:
        t, q = np.asarray(traj.t, dtype=float), np.asarray(traj.q, dtype=float)
        if len(t) > MAX_SAMPLES:
            keep = np.unique(np.linspace(0, len(t) - 1, MAX_SAMPLES).round().astype(int))
            t, q = t[keep], q[keep]
        return Segment(skill, t, q)


@dataclass
class Step:
    """What happened for one block: the arm's ``segments``, the block's ``pose`` as seen after it was placed
    (4x4, world; None where unknown), every block's pose seen then (``observed``), the arm's joints ``q`` after."""

    block: str
    segments: list[Segment] = field(default_factory=list)
    pose: np.ndarray | None = None
    observed: dict[str, np.ndarray] = field(default_factory=dict)
    q: np.ndarray | None = None


@dataclass
class ViewData:
    """A structure to show and what is known of its build.

    ``kind``: "plan", "report", "replay" or "live"; ``order``: block ids in
    construction order; ``outcomes``: the report's per-block entries by id
    (empty for a plan); ``steps``: what the arm did per block, by id (empty
    unless recorded); ``report``: the report as a dict, where there is one.
    """

    structure: Structure
    order: list[str]
    kind: str
    source: str = ""
    outcomes: dict[str, dict[str, Any]] = field(default_factory=dict)
    steps: dict[str, Step] = field(default_factory=dict)
    report: dict[str, Any] | None = None

    def summary(self) -> str:
        """One line: the structure, its blocks, and how the build went where known."""
        s = f"{self.structure.name}: {len(self.order)} blocks ({self.kind})"
        r = self.report
        if r:
            placed = sum(bool(b.get("success")) for b in r.get("blocks", []))
            status = "success" if r.get("success") else "FAILED"
            s += f", {r.get('backend', '?')} build {status}, {placed}/{len(self.order)} placed"
            if r.get("max_pos_err_mm") is not None:
                s += f", worst error {r['max_pos_err_mm']:.2f} mm"
        return s

    def replay_dict(self) -> dict[str, Any]:
        """The replay file's content (JSON-ready)."""
        return {
            "replay_version": REPLAY_VERSION,
            "spec": self.source,
            "structure": self.structure.name,
            "order": list(self.order),
            "steps": [_step_dict(self.steps[b]) for b in self.order if b in self.steps],
            "report": self.report,
        }

    def write_replay(self, path: Path) -> None:
        """Write the replay file atomically (a failed write leaves no half file)."""
        path = Path(path)
        tmp = path.with_suffix(path.suffix + ".tmp")
        tmp.write_text(json.dumps(self.replay_dict()), encoding="utf-8")
        tmp.replace(path)


def _step_dict(st: Step) -> dict[str, Any]:
    def mat(T: np.ndarray) -> list[list[float]]:
        return [[round(float(x), 6) for x in row] for row in np.asarray(T)]

    return {
        "block": st.block,
        "segments": [
            {
                "skill": s.skill,
                "t": [round(float(x), 4) for x in s.t],
                "q": [[round(float(x), 5) for x in r] for r in s.q],
            }
            for s in st.segments
        ],
        "pose": None if st.pose is None else mat(st.pose),
        "observed": {k: mat(v) for k, v in st.observed.items()},
        "q": None if st.q is None else [round(float(x), 5) for x in st.q],
    }


class Tracker:
    """A ``BuildOptions.on_event`` callback that gathers a build into ``self.data`` (kind "live").

    ``on_change(block)``, where given, is called after each event that changes
    what is shown (a trajectory about to run, a block placed, the end).
    """

    def __init__(self, structure: Structure, *, on_change: Any = None) -> None:
        self.data = ViewData(structure, list(structure.ids), "live", source=str(structure.source))
        self.on_change = on_change

    def __call__(self, ev: BuildEvent) -> None:
        d = self.data
        if ev.kind == "plan":
            d.order = list(ev.data["order"])
        elif ev.kind == "trajectory" and ev.block is not None:
            d.steps.setdefault(ev.block, Step(ev.block)).segments.append(
                Segment.of(ev.skill or "", ev.data["trajectory"])
            )
        elif ev.kind == "placed" and ev.block is not None:
            st = d.steps.setdefault(ev.block, Step(ev.block))
            st.pose = np.asarray(ev.data["pose"], dtype=float)
            st.observed = {k: np.asarray(v, dtype=float) for k, v in ev.data.get("observed", {}).items()}
            st.q = np.asarray(ev.data["q"], dtype=float)
            out: BlockOutcome = ev.data["outcome"]
            d.outcomes[ev.block] = _outcome_dict(out)
        elif ev.kind == "done":
            rep: BuildReport = ev.data["report"]
            d.report = rep.to_dict()
            d.outcomes = {b["id"]: b for b in d.report["blocks"]}
        else:
            return
        if self.on_change is not None:
            self.on_change(ev.block)


def _outcome_dict(out: BlockOutcome) -> dict[str, Any]:
    return asdict(out)


def _spec_path(src: str, where: Path) -> Path:
    """The spec a file names: as written (from the current folder, or the file's), else a shipped spec by name."""
    p = Path(src)
    for cand in (p, where.parent / p):
        if cand.is_file():
            return cand
    shipped = resources.files("specs") / p.name
    if shipped.is_file():
        return Path(str(shipped))
    raise SpecError(f"{where}: its spec {src!r} is not found (neither from here nor as a shipped spec)")


def load(path: str | Path) -> ViewData:
    """Read a plan (``plan.json``), a build report (``--report``) or a replay file into :class:`ViewData`.

    A report with a replay file next to it (``NAME.replay.json`` for
    ``NAME.json``) is read with the replay.  Raises ``SpecError`` naming the
    file for one that is missing, not JSON, or none of the three.
    """
    p = Path(path)
    if not p.is_file():
        raise SpecError(f"{p}: no such file; give a plan.json (tamp.build --plan-only), a --report or a replay file")
    try:
        raw = json.loads(p.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise SpecError(f"{p}: not a JSON file ({exc})") from None
    if not isinstance(raw, dict):
        raise SpecError(f"{p}: not a plan, report or replay file (its top level is not an object)")
    try:
        if "replay_version" in raw:
            return _from_replay(raw, p)
        if "report_version" in raw:
            twin = p.with_name(p.stem + ".replay.json")
            if twin.is_file():
                return _from_replay(json.loads(twin.read_text(encoding="utf-8")), twin)
            return _from_report(raw, p)
        if "steps" in raw and "order" in raw and "source" in raw:
            structure = load_spec(_spec_path(str(raw["source"]), p))
            return ViewData(structure, [str(b) for b in raw["order"]], "plan", source=str(raw["source"]))
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        raise SpecError(f"{p}: malformed ({type(exc).__name__}: {exc})") from None
    except TampError as exc:
        raise SpecError(f"{p}: {exc}") from None
    raise SpecError(f"{p}: not a plan (plan.json), a build report (report_version) or a replay (replay_version)")


def _from_report(raw: dict[str, Any], p: Path) -> ViewData:
    structure = load_spec(_spec_path(str(raw["spec"]), p))
    outcomes = {str(b["id"]): b for b in raw["blocks"]}
    return ViewData(structure, [str(b) for b in raw["order"]], "report", str(raw["spec"]), outcomes, report=raw)


def _from_replay(raw: dict[str, Any], p: Path) -> ViewData:
    if raw.get("replay_version") != REPLAY_VERSION:
        raise SpecError(f"{p}: replay version {raw.get('replay_version')!r}; this viewer reads {REPLAY_VERSION}")
    structure = load_spec(_spec_path(str(raw["spec"]), p))
    steps: dict[str, Step] = {}
    for s in raw["steps"]:
        segs = [Segment(str(g["skill"]), np.asarray(g["t"], float), np.asarray(g["q"], float).reshape(-1, 6))
                for g in s["segments"]]  # fmt: skip
        steps[str(s["block"])] = Step(
            str(s["block"]),
            segs,
            None if s["pose"] is None else np.asarray(s["pose"], float).reshape(4, 4),
            {str(k): np.asarray(v, float).reshape(4, 4) for k, v in s["observed"].items()},
            None if s["q"] is None else np.asarray(s["q"], float),
        )
    report = raw.get("report")
    outcomes = {str(b["id"]): b for b in report["blocks"]} if report else {}
    return ViewData(structure, [str(b) for b in raw["order"]], "replay", str(raw["spec"]), outcomes, steps, report)
