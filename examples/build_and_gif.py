"""Build a shipped spec in simulation and save a GIF of the build.

    python examples/build_and_gif.py rect_stack_2 --out out/gif

The same as ``python -m tamp.build rect_stack_2 --render out/gif``, written
with the library's functions so you can change any step.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from tamp.backends.sim import SimBackend
from tamp.build import resolve_spec
from tamp.order import construction_order
from tamp.pipeline import BuildOptions, build
from tamp.sim_scene import build_sim_scene
from tamp.spec import load_spec


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("spec", nargs="?", default="rect_stack_2")
    ap.add_argument("--out", type=Path, default=Path("out/gif"))
    ap.add_argument("--place-policy", default="scripted")
    a = ap.parse_args()
    structure = load_spec(resolve_spec(a.spec))
    order = construction_order(structure)
    opts = BuildOptions(render_dir=a.out, place_policy=a.place_policy)
    with SimBackend(scene_builder=lambda c: build_sim_scene(c, structure)) as backend:
        report = build(structure, backend, order=order, options=opts)
    print(report.table())
    print(f"GIF: {a.out / 'build.gif'}")
    return 0 if report.success else 1


if __name__ == "__main__":
    raise SystemExit(main())
