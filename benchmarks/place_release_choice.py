"""Probe: how much a per-placement choice between letting go on the seat and backing off first could gain; JSON.

    python benchmarks/place_release_choice.py --episodes 1000 --seed 1001000 --lift 0.002

Every episode (SL, ``cell``, ``guarded`` reading the estimator's positions) is run twice on the same
seed: as ``guarded`` is (let go on felt contact) and with ``release_lift`` (backed off first).  Up to
the step the wrist feels contact the two rollouts are the same, so the observation of that step is
what a policy deciding between them would see.  Reported: each way's success and error, the oracle
that picks the better one per episode, and a ridge regression on features of that observation (the
wrench, the held block's velocities, its believed offset from the target, the time, the TCP-held
offset, the rotation error), cross-validated over 5 folds, that picks the back-off where it predicts a
lower loss (a failed placement counts ``--fail-mm``).  Default seeds: the validation range, apart
from the 1,000 reported held-out ones.  Not a shipped controller.
"""

from __future__ import annotations

import argparse
import json
from typing import Any

import numpy as np

from skills.placing import PlaceBlockEnv, PlaceEnvConfig
from skills.placing.guarded import GuardedPlacer
from skills.placing.spaces import OBS_LAYOUT_WRENCH as L


def _features(o: np.ndarray) -> np.ndarray:
    e = o[L["held_target_pos"]] - o[L["held_pos"]]
    return np.concatenate([
        o[L["wrench"]], o[L["held_vel"]], o[L["held_angvel"]], e, o[L["time"]],
        o[L["tcp_pos"]] - o[L["held_pos"]], o[L["held_rot"]] - o[L["held_target_rot"]],
    ])  # fmt: skip


def _run(env: PlaceBlockEnv, policy: GuardedPlacer, seed: int) -> tuple[np.ndarray | None, dict[str, Any]]:
    obs, _ = env.reset(seed=seed)
    at_contact, done, info = None, False, {}
    while not done:
        a = policy(obs)
        if at_contact is None and policy.latched:
            at_contact = _features(obs)
        obs, _, done, _, info = env.step(a)
    return at_contact, info


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=1001000)
    ap.add_argument("--lift", type=float, default=0.002, help="release_lift (m) of the backed-off rollout")
    ap.add_argument("--fail-mm", type=float, default=10.0, help="the loss of a failed placement (mm)")
    a = ap.parse_args()
    kw = {"block": "sl", "wrench_obs": True, "uncertainty": "cell", "estimator": "kalman", "exact_reset": True}
    env = PlaceBlockEnv(**kw)
    cfg = PlaceEnvConfig.from_dict(kw)
    seat, lifted = GuardedPlacer.for_config(cfg), GuardedPlacer.for_config(cfg, release_lift=a.lift)
    X, loss = [], []
    for seed in range(a.seed, a.seed + a.episodes):
        x, i0 = _run(env, seat, seed)
        _, i1 = _run(env, lifted, seed)
        if x is None:
            continue
        X.append(x)
        loss.append([1e3 * i["pos_err"] if i["is_success"] else a.fail_mm for i in (i0, i1)])
    env.close()
    Xa, La = np.array(X), np.array(loss)
    ok = (La < a.fail_mm).all(axis=1)
    Xs = np.c_[(Xa - Xa.mean(0)) / (Xa.std(0) + 1e-9), np.ones(len(Xa))]
    D = La[:, 1] - La[:, 0]
    folds = np.array_split(np.random.default_rng(0).permutation(len(Xs)), 5)
    lift = np.zeros(len(Xs), dtype=bool)
    for k, test in enumerate(folds):
        train = np.concatenate([f for j, f in enumerate(folds) if j != k])
        w = np.linalg.solve(Xs[train].T @ Xs[train] + 10.0 * np.eye(Xs.shape[1]), Xs[train].T @ D[train])
        lift[test] = Xs[test] @ w < 0.0

    def row(lv: np.ndarray) -> dict[str, float]:
        return {"success": float((lv < a.fail_mm).mean()), "mean_loss_mm": float(lv.mean()),
                "mean_err_mm_where_both_succeed": float(lv[ok].mean())}  # fmt: skip

    out = {
        "benchmark": "place_release_choice", "block": "sl", "uncertainty": "cell", "estimator": "kalman",
        "episodes": len(Xa), "seeds": [a.seed, a.seed + a.episodes - 1], "lift_m": a.lift, "fail_mm": a.fail_mm,
        "on_the_seat": row(La[:, 0]), "backed_off": row(La[:, 1]), "oracle": row(La.min(axis=1)),
        "ridge_choice_5fold": {**row(np.where(lift, La[:, 1], La[:, 0])), "backed_off_share": float(lift.mean())},
    }  # fmt: skip
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
