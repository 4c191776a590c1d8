"""Command line: plan and build a structure from a spec.

    python -m tamp.build [SPEC] [--backend {sim,ur10}] [--plan-only] [--gui]
                         [--report PATH] [--render DIR] [--out DIR] [--debug]

SPEC is a path, or the name of a shipped spec (``sl_tower.yaml`` or just
``sl_tower``), found in the ``specs`` package when no such file exists in the
current directory.  A ``TampError`` becomes one line on stderr starting with
``error:`` and exit status 2 (``--debug`` shows the traceback instead).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from importlib import resources
from pathlib import Path

from skills.placing.uncertainty import PRESETS
from tamp.backends.registry import BACKENDS, open_backend
from tamp.backends.ur10_config import add_ur10_arguments
from tamp.errors import SpecError, TampError, did_you_mean
from tamp.pipeline import BuildOptions, build
from tamp.plan import PlanOutcome, plan_structure, write_outputs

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
        help="where to build: 'sim' (PyBullet with physics) or 'ur10' (the real arm through ur_rtde) "
        "(default: sim)",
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
        "shipped residual TD3 policy on top of the scripted controller), or a path to an SB3 zip",
    )
    parser.add_argument(
        "--uncertainty",
        default="none",
        choices=tuple(PRESETS),
        help="sim backend: place as in a real cell whose table height, grasp and sensing are off ('cell'; "
        "'cell_camera' adds a camera's pose-estimate bias); errors are still measured against the true poses "
        "(default: none, the exact simulated cell)",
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
        motion = f"{w.displacement * 1000:.2f} mm {w.rotation_deg:.2f} deg" if w else "-"
        kind = s.block(step.block_id).type.name
        print(f"  {i + 1:3d}. {step.block_id:<{width}}  {kind:<6} max motion {motion}")
    print(f"wrote {paths['report']}, {paths['dot'].name}, {paths['png'].name}")
    t = outcome.timings
    print(
        f"planned in {t['total_s']:.2f} s (load {t['load_s']:.2f}, compile {t['compile_s']:.2f}, "
        f"order {t['order_s']:.2f})"
    )


def run(args: argparse.Namespace) -> int:
    """Plan the spec; then, unless ``--plan-only``, build it on the chosen backend."""
    if not args.settle_s > 0:
        raise SpecError(f"--settle-s must be positive, got {args.settle_s}")
    outcome = plan_structure(resolve_spec(args.spec), settle_s=args.settle_s)
    out_dir = args.out if args.out is not None else Path("out") / outcome.structure.name
    paths = write_outputs(outcome, out_dir)
    _print_plan(outcome, paths, quiet=args.quiet)
    if args.plan_only:
        return 0
    return build_structure(outcome, args)


def build_structure(outcome: PlanOutcome, args: argparse.Namespace) -> int:
    """Build the planned structure on the chosen backend; exit 0 only if every block is placed."""
    if args.max_attempts < 1:
        raise SpecError(f"--max-attempts must be at least 1, got {args.max_attempts}")
    if args.uncertainty != "none" and args.backend != "sim":
        raise SpecError(f"--uncertainty {args.uncertainty} models a real cell in simulation; the {args.backend} "
                        "backend is one: drop --uncertainty")  # fmt: skip
    opts = BuildOptions(
        max_attempts=args.max_attempts, place_policy=args.place_policy, seed=args.seed, uncertainty=args.uncertainty,
        progress=not args.no_progress and not args.quiet, render_dir=args.render,
        observe_blocks=args.backend == "sim",
    )  # fmt: skip
    with open_backend(args.backend, outcome.structure, args) as backend:
        report = build(outcome.structure, backend, order=outcome.order.order, options=opts)
    print(report.table())
    if args.report is not None:
        report.write(args.report)
        print(f"wrote {args.report}")
    if args.render is not None:
        print(f"wrote {args.render}/step_*.png and {args.render}/build.gif")
    return 0 if report.success else 1


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit status (0 ok, 2 for a TampError)."""
    args = make_parser().parse_args(argv)
    try:
        return run(args)
    except TampError as exc:
        if args.debug:
            raise
        print(f"error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
