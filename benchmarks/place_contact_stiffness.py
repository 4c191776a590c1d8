"""What stiffer block contacts do to the placing controllers; prints one line per case.

    python benchmarks/place_contact_stiffness.py [--episodes 20] [--stiffness 3e4 1e5 1e6]

For PyBullet's default contacts (``contact_stiffness=None``) and each given
stiffness (N/m, critically damped for a block), both block types:
``scripted`` without uncertainty on held-out seeds (the baseline that must
stay at about 0.2 mm and 100 %), ``scripted`` with only the table's height
error (training seeds from 5000: the pushing case) and ``guarded`` under
``cell`` (training seeds from 5000).  Success, mean error (mm), mean base
displacement (mm), peak force mean / p95 (N).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from skills.placing import TEST_SEED_START, GuardedPlacer, PlaceEnvConfig, ScriptedPlacer
from skills.placing.evaluate import evaluate

CASES = (("scripted", "none"), ("scripted", {"table_height": 0.003}), ("guarded", "cell"))


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--stiffness", type=float, nargs="+", default=[3e4, 1e5, 1e6])
    args = ap.parse_args(argv)
    for k in [None, *args.stiffness]:
        for block in ("rect", "sl"):
            for ctrl, unc in CASES:
                kw = {"block": block, "contact_stiffness": k, "uncertainty": unc, "wrench_obs": ctrl == "guarded"}
                cls = GuardedPlacer if ctrl == "guarded" else ScriptedPlacer
                pol = cls.for_config(PlaceEnvConfig.from_dict(kw))
                seed = TEST_SEED_START if unc == "none" else 5000
                r = evaluate(pol, block=block, episodes=args.episodes, seed=seed, env_kwargs=kw, progress=False)
                print(
                    f"stiffness {k} {block} {ctrl} {unc}: success {r['success_rate']:.2f} "
                    f"error {r['mean_pos_err_mm']:.2f} mm base {r['mean_base_disp_mm']:.2f} mm "
                    f"peak {r['peak_force_n_mean']:.1f} / {r['peak_force_n_p95']:.1f} N",
                    flush=True,
                )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
