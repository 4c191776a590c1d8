"""Command line: plan and build a structure from a spec.

    python -m tamp.build [SPEC] [--backend {sim,ur10}] [--plan-only] [--gui] [--planner {rrt_connect,rrt_star}]
                         [--report PATH] [--render DIR] [--out DIR] [--debug]

SPEC is a path, or the name of a shipped spec (``sl_tower.yaml`` or just
``sl_tower``), found in the ``specs`` package when no such file exists in the
current directory.  A ``TampError`` becomes one line on stderr starting with
``error:`` and exit status 2 (``--debug`` shows the traceback instead).
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import math
import os
import signal
import sys
import tempfile
import threading
from collections.abc import Sequence
from importlib import resources
from pathlib import Path

from skills.motion import PLANNERS
from skills.placing.config import ESTIMATORS
from skills.placing.policies import load_policy, trained_estimator_conflict
from skills.placing.uncertainty import PRESETS
from tamp.backends.registry import BACKENDS, open_backend
from tamp.backends.ur10_config import add_ur10_arguments, planning_gripper
from tamp.calibration import TableCalibration, apply_calibration, default_calibration_path, load_calibration
from tamp.errors import BuildStopped, Interrupted, SpecError, TampError, did_you_mean
from tamp.pipeline import BuildOptions, build
from tamp.plan import PlanOutcome, plan_structure, write_outputs
from tamp.report import BuildReport
from tamp.view.live import LiveSession, replay_path

DEFAULT_SPEC = "sl_tower.yaml"


def shipped_specs() -> dict[str, Path]:
    """The specs shipped in the ``specs`` package, by file name."""
    root = resources.files("specs")
    return {p.name: Path(str(p)) for p in root.iterdir() if p.name.endswith(".yaml")}


def resolve_spec(arg: str) -> Path:
    """A spec argument as a path: an existing file, else a shipped spec of that name.

    Raises ``SpecError`` with the shipped names (and a suggestion) when neither exists.
    """
    p = Path(arg)
    if p.is_file():
        return p
    shipped = shipped_specs()
    if p.parent == Path("."):
        for name in (p.name, p.name + ".yaml"):
            if name in shipped:
                return shipped[name]
    if p.exists():
        raise SpecError(f"{arg}: not a file")
    names = sorted(shipped)
    hint = did_you_mean(p.name, names) or did_you_mean(p.name + ".yaml", names)
    raise SpecError(f"{arg}: no such spec file{hint}; shipped specs: {', '.join(names)}")


def make_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m tamp.build",
        description="Load a structure spec, validate it, compile its dependency graph and find a construction "
        "order in which every intermediate structure is stable.",
    )
    parser.add_argument(
        "spec",
        nargs="?",
        default=DEFAULT_SPEC,
        metavar="SPEC",
        help=f"spec file, or the name of a shipped spec (default: {DEFAULT_SPEC})",
    )
    parser.add_argument(
        "--plan-only",
        action="store_true",
        help="stop after planning: print the order and write plan.json, graph.dot and graph.png",
    )
    parser.add_argument(
        "--backend",
        choices=BACKENDS,
        default="sim",
        help="where to build: 'sim' (PyBullet with physics) or 'ur10' (the real arm through ur_rtde) (default: sim)",
    )
    parser.add_argument("--gui", action="store_true", help="show the PyBullet window (sim backend)")
    parser.add_argument("--report", type=Path, metavar="PATH", help="write the build report (JSON) here")
    parser.add_argument(
        "--render", type=Path, metavar="DIR", help="write a PNG of the scene after each step and build.gif (sim)"
    )
    parser.add_argument(
        "--place-policy",
        default="scripted",
        metavar="POLICY",
        help="placing controller: 'scripted' (the structure-aware scripted controller, the default), 'guarded' "
        "(the same, force-guarded: it descends until the wrist feels contact, for an uncertain cell), 'td3' (the "
        "shipped TD3 policy: a small learned residual on top of the guarded controller, trained under the 'cell' "
        "model), or a path to an SB3 zip",
    )
    parser.add_argument(
        "--uncertainty",
        default="none",
        choices=tuple(PRESETS),
        help="sim backend: place as in a real cell whose table height, grasp and sensing are off ('cell'; "
        "'cell_camera' adds a camera's pose-estimate bias); errors are still measured against the true poses "
        "(default: none, the exact simulated cell)",
    )
    parser.add_argument(
        "--place-estimator",
        default=None,
        choices=ESTIMATORS,
        help="what the scripted or guarded placer reads: the raw readings ('none', the default) or the positions "
        "filtered with the observed velocities ('kalman', skills.placing.estimate; for a noisy cell such as "
        "--uncertainty cell); a learned policy reads what it was trained with",
    )
    parser.add_argument(
        "--trust-policy",
        action="store_true",
        help="load a --place-policy SB3 zip even where only unpickling can read it (that runs code from the "
        "file: only for files you made yourself)",
    )
    parser.add_argument(
        "--planner",
        choices=tuple(PLANNERS),
        default="rrt_connect",
        help="transport planner where the straight line is blocked: 'rrt_connect' (the via points' or RRT-connect's "
        "first path, then shortcuts) or 'rrt_star' (RRT* from that path for 1 s more: shorter paths, asymptotically "
        "optimal) (default: rrt_connect)",
    )
    parser.add_argument(
        "--timing",
        choices=("rest_to_rest", "toppra"),
        default="rest_to_rest",
        help="how free-space motions are timed: 'rest_to_rest' (ruckig, stopping at each waypoint of the checked "
        "path) or 'toppra' (time-optimal through the via points, its executed path re-checked at the same margin, "
        "rest to rest where that fails) (default: rest_to_rest)",
    )
    parser.add_argument("--max-attempts", type=int, default=3, metavar="N", help="tries per block (default: 3)")
    parser.add_argument("--seed", type=int, default=0, help="planner seed (default: 0)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument(
        "--out",
        type=Path,
        default=None,
        metavar="DIR",
        help="folder for plan.json, graph.dot and graph.png (default: out/<structure name>)",
    )
    parser.add_argument(
        "--settle-s",
        type=float,
        default=1.0,
        metavar="S",
        help="simulated seconds each intermediate structure must stand still (default: 1.0)",
    )
    parser.add_argument(
        "--calibration",
        type=Path,
        default=None,
        metavar="PATH",
        help="table calibration written by python -m tamp.calibrate (default with --backend ur10: "
        f"{default_calibration_path()} if it exists)",
    )
    parser.add_argument("--view", action="store_true", help="show the build live in the browser (prints the URL)")
    parser.add_argument("--view-port", type=int, default=8080, metavar="P", help="port of --view (default: 8080)")
    parser.add_argument(
        "--record",
        action="store_true",
        help="write a replay file next to --report (NAME.replay.json; python -m tamp.view)",
    )
    parser.add_argument("--force", action="store_true", help="overwrite an existing --report file or --render folder")
    parser.add_argument("-q", "--quiet", action="store_true", help="print only the order, one block id a line")
    parser.add_argument("--debug", action="store_true", help="show the full traceback of an error")
    add_ur10_arguments(parser)
    return parser


def _print_plan(outcome: PlanOutcome, paths: dict[str, Path], *, quiet: bool) -> None:
    res = outcome.order
    if quiet:
        for step in res.order:
            print(step.block_id)
        return
    s = outcome.structure
    print(f"{s.name} ({s.source}): {len(s.blocks)} blocks, {outcome.graph.number_of_edges()} ordering edges")
    if res.first_failure is not None:
        f = res.first_failure
        print(f"  the spec's own order fails after [{', '.join(f.prefix)}] adding {f.step!r}: {f.result.describe()}")
    print(f"construction order ({res.n_checks} stability checks, every prefix stable):")
    width = max(len(st.block_id) for st in res.order)
    for i, (step, check) in enumerate(zip(res.order, res.checks, strict=True)):
        w = check.worst
        motion = f"max motion {w.displacement * 1000:.2f} mm {w.rotation_deg:.2f} deg" if w else "-"
        if check.method == "equilibrium":
            motion = "in static equilibrium"
        kind = s.block(step.block_id).type.name
        turn = outcome.regrasps.get(step.block_id)
        if turn is not None:
            faces = ", ".join(f"its {pd.rest.name()} face" for pd in turn.put_downs)
            motion += f"; regrasped first: put down on {faces} in the regrasp area"
        print(f"  {i + 1:3d}. {step.block_id:<{width}}  {kind:<6} {motion}")
    batches = s.scene.batches()
    if len(batches) > 1:
        sizes = ", ".join(str(len(b)) for b in batches)
        print(f"more blocks than pickup pockets: {len(batches)} batches of {sizes} blocks, the table refilled "
              "between them (plan.json: pickup.batches says which block goes in which pocket)")  # fmt: skip
    print(f"wrote {paths['report']}, {paths['dot'].name}, {paths['png'].name}")
    t = outcome.timings
    print(
        f"planned in {t['total_s']:.2f} s (load {t['load_s']:.2f}, compile {t['compile_s']:.2f}, "
        f"order {t['order_s']:.2f})"
    )


def _writable_dir(path: Path, flag: str) -> None:
    """Raise ``SpecError`` unless ``path`` is (or can be made) a folder we can write into."""
    if path.exists() and not path.is_dir():
        raise SpecError(f"{flag} {path}: exists and is not a folder")
    probe = path
    while not probe.exists():
        probe = probe.parent
    if not probe.is_dir():
        raise SpecError(f"{flag} {path}: {probe} is not a folder")
    try:  # os.access says yes to root on a read-only file system: try it
        fd, tmp = tempfile.mkstemp(dir=probe, prefix=".tamp-probe-")
        os.close(fd)
        os.unlink(tmp)
    except OSError as exc:
        raise SpecError(f"{flag} {path}: cannot write in {probe} ({exc.strerror}); choose another path") from None


def check_outputs(args: argparse.Namespace) -> None:
    """Check every output path before any work (right kind, writable, not another run's unless ``--force``)."""
    if args.report is not None:
        r = Path(args.report)
        if r.is_dir():
            raise SpecError(f"--report {r}: is a folder; give a file name such as {r / 'report.json'}")
        if r.exists() and not args.force:
            raise SpecError(f"--report {r}: exists (another run's?); pass --force to overwrite it or choose another")
        _writable_dir(r.parent if str(r.parent) else Path("."), "--report")
    if args.render is not None:
        d = Path(args.render)
        _writable_dir(d, "--render")
        if d.is_dir() and any(d.glob("step_*.png")) and not args.force:
            raise SpecError(f"--render {d}: holds another run's pictures; pass --force to overwrite or choose another")
    if args.record:
        if args.report is None:
            raise SpecError("--record writes the replay file next to the report: give --report PATH too")
        rp = replay_path(args.report)
        if rp.exists() and not args.force:
            raise SpecError(f"--record: {rp} exists (another run's?); pass --force to overwrite it or choose another")
    _writable_dir(Path(args.out) if args.out is not None else Path("out"), "--out")


def _check_numbers(args: argparse.Namespace) -> None:
    if not (math.isfinite(args.settle_s) and 0 < args.settle_s <= 600):
        raise SpecError(f"--settle-s must be positive, finite and at most 600 s, got {args.settle_s}")
    if args.max_attempts < 1 or args.max_attempts > 100:
        raise SpecError(f"--max-attempts must be between 1 and 100, got {args.max_attempts}")


def _load_calibration(args: argparse.Namespace) -> tuple[Path | None, dict[str, TableCalibration]]:
    """The calibration file a build uses (``--calibration``, else on ur10 the default file if it exists)."""
    path = args.calibration
    if path is None and args.backend == "ur10" and default_calibration_path().is_file():
        path = default_calibration_path()
    return path, (load_calibration(path) if path is not None else {})


def _calibrated(
    outcome: PlanOutcome, path: Path | None, tables: dict[str, TableCalibration], *, quiet: bool
) -> PlanOutcome:
    """The outcome with its scene's tables moved to the calibration, saying which one is used.

    The construction order stays: moving a table moves its blocks with it (the place
    table carries the place frame), which changes no support, approach or stability.
    """
    if path is None:
        if not quiet:
            print("calibration: none (the spec's nominal table poses; python -m tamp.calibrate measures them)")
        return outcome
    s = outcome.structure
    moved = dataclasses.replace(s, scene=apply_calibration(s.scene, tables))
    if not quiet:
        said = ", ".join(f"{n} table centre ({', '.join(f'{v:.4f}' for v in t.center)}) m" for n, t in tables.items())
        print(f"calibration: {path} ({said or 'no tables'})")
    return dataclasses.replace(outcome, structure=moved)


def run(args: argparse.Namespace) -> int:
    """Plan the spec; then, unless ``--plan-only``, build it on the chosen backend."""
    _check_numbers(args)
    check_outputs(args)
    calibration = _load_calibration(args)
    outcome = plan_structure(
        resolve_spec(args.spec), settle_s=args.settle_s, progress=not args.no_progress and not args.quiet
    )
    outcome = _calibrated(outcome, *calibration, quiet=args.quiet or args.backend != "ur10" and calibration[0] is None)
    out_dir = args.out if args.out is not None else Path("out") / outcome.structure.name
    paths = write_outputs(outcome, out_dir)
    _print_plan(outcome, paths, quiet=args.quiet)
    if args.plan_only:
        return 0
    return build_structure(outcome, args)


def build_structure(outcome: PlanOutcome, args: argparse.Namespace) -> int:
    """Build the planned structure on the chosen backend; exit 0 only if every block is placed."""
    if args.uncertainty != "none" and args.backend != "sim":
        raise SpecError(f"--uncertainty {args.uncertainty} models a real cell in simulation; the {args.backend} "
                        "backend is one: drop --uncertainty")  # fmt: skip
    _check_policy(outcome, args)
    if args.timing == "toppra" and importlib.util.find_spec("toppra") is None:
        raise SpecError("--timing toppra needs the toppra package: pip install 'tamp-assembly[timing]' (or toppra)")
    opts = BuildOptions(
        max_attempts=args.max_attempts, place_policy=args.place_policy, seed=args.seed, uncertainty=args.uncertainty,
        place_estimator=args.place_estimator, trust_policy=args.trust_policy, planner=args.planner, timing=args.timing,
        progress=not args.no_progress and not args.quiet, render_dir=args.render,
        observe_blocks=args.backend == "sim",
        on_refill=None if args.backend == "sim" else ask_refill,
    )  # fmt: skip
    live = LiveSession(outcome.structure, view=args.view, record=replay_path(args.report) if args.record else None,
                       port=args.view_port)  # fmt: skip
    opts.on_event = live.on_event if live.active else None
    try:
        return _build_and_report(outcome, args, opts)
    finally:
        live.close()


def _build_and_report(outcome: PlanOutcome, args: argparse.Namespace, opts: BuildOptions) -> int:
    try:
        with open_backend(args.backend, outcome.structure, args) as backend:
            report = build(outcome.structure, backend, order=outcome.order.order, options=opts,
                           gripper=planning_gripper(args))  # fmt: skip
    except BuildStopped as exc:
        # The arm is stopped; keep the record and say in one line what stopped where.
        partial: BuildReport = exc.report  # type: ignore[assignment]
        print(partial.table())
        _write_report(partial, args.report)
        print(f"error: {' '.join(str(exc).split())}", file=sys.stderr)
        return exc.exit_status
    print(report.table())
    _write_report(report, args.report)
    if args.render is not None:
        print(f"wrote {args.render}/step_*.png and {args.render}/build.gif")
    return 0 if report.success else 1


def ask_refill(batch: int, pockets: list[tuple[str, int | None, tuple[float, float]]]) -> None:
    """Ask the operator to put the next batch of blocks into the pickup pockets; return once they say so.

    End of input (no operator) or Ctrl-C stops the build (:class:`tamp.errors.Interrupted`).
    """
    print(f"refill the pickup table for batch {batch + 1}: put each block in its pocket (world frame, m):")
    for bid, index, (x, y) in pockets:
        name = f"pocket {index}" if index is not None else "its own pocket"
        print(f"  {bid:<16} {name:<14} at ({x:.3f}, {y:.3f})")
    try:
        input("press Enter when the blocks are in their pockets (Ctrl-C stops the build): ")
    except EOFError:
        raise Interrupted(f"no answer from the operator at the refill for batch {batch + 1} (end of input)",
                          exit_status=2) from None  # fmt: skip


def _check_policy(outcome: PlanOutcome, args: argparse.Namespace) -> None:
    """Load the placing policy for every block kind of the structure before anything moves (a missing,
    unsafe or tampered-with policy is one line and exit 2, not a stop with a block in the gripper)."""
    kinds = {b.type.name if b.type.name in ("rect", "sl") else "rect" for b in outcome.structure.blocks}
    for kind in sorted(kinds):
        _, env_kwargs, name = load_policy(args.place_policy, kind, trust=args.trust_policy)
        trained = trained_estimator_conflict(name, env_kwargs, args.place_estimator)
        if trained is not None:
            raise SpecError(f"--place-estimator {args.place_estimator}: the {kind} placing policy {name} reads "
                            f"'{trained}' (it was trained with it); drop --place-estimator")  # fmt: skip


def _write_report(report: BuildReport, path: Path | None) -> None:
    """Write the report where asked; when that fails, next to the system's temporary files (and say where)."""
    if path is None:
        return
    try:
        report.write(Path(path))
        print(f"wrote {path}")
    except OSError as exc:
        fd, fallback = tempfile.mkstemp(prefix="tamp-report-", suffix=".json")
        os.close(fd)
        report.write(Path(fallback))
        print(f"error: could not write {path} ({exc.strerror}); the report is in {fallback}", file=sys.stderr)


def _terminate(signum: int, frame: object) -> None:
    raise Interrupted("terminated (SIGTERM)", exit_status=143)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit status.

    0: built (or planned) and every block placed within tolerance, none disturbed;
    1: the build ran to its end but a block failed or was disturbed;
    2: a user error, or a fault of the robot/backend that stopped the build (one line on stderr);
    130: Ctrl-C; 143: SIGTERM (the arm stopped, the partial report written).
    """
    status = _main(argv)
    ur10 = sys.modules.get("tamp.backends.ur10.connection")
    if argv is None and ur10 is not None:
        # The command line: if a ur_rtde call never returned, leave with this status at exit
        # rather than run its destructors under the call (see connection.call_bounded).
        ur10.exit_status(status)
    return status


def _main(argv: Sequence[str] | None) -> int:
    args = make_parser().parse_args(argv)
    previous = (
        signal.signal(signal.SIGTERM, _terminate) if threading.current_thread() is threading.main_thread() else None
    )
    try:
        return run(args)
    except KeyboardInterrupt:
        print("error: interrupted (Ctrl-C)", file=sys.stderr)
        return 130
    except Interrupted as exc:
        print(f"error: {exc}", file=sys.stderr)
        return exc.exit_status
    except TampError as exc:
        if args.debug:
            raise
        print(f"error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":
    sys.exit(main())
