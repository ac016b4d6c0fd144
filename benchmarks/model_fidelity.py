"""Model fidelity: a learned downwash bundle against the SITL's mean downwash field.

Like ``label_accuracy.py``, this reads the SITL's hidden field only to score; the
bundles it scores were learned from logs by the real chain (``ndp demo`` or
``ndp train``). The truth at a relative state is the mean force the lower vehicle
feels, level, with the field evaluated at each of its rotors (a quarter each) and the
source delayed by dz / v_i as the SITL does (so it depends on the upper vehicle's
own velocity, which the network cannot see; the plan fixes it).

Two sets of points:

- (a) a grid at zero relative velocity: dz 0.4-1.6 m, |dx|, |dy| <= 1 m;
- (b) the relative states of the experiment plan (``pipelines/paper_experiment.toml``): every
  control period of the pattern where the neighbour is above and within the gating radius,
  from the plan's own reference paths (the upper vehicle's world velocity and thrust ratio
  come from the same paths).

It prints the RMSE of the force vector on each set, the predicted over true F_z on the jet
axis at dz 0.5 and 0.6 m (zero relative velocity), and the largest predicted |F| outside the
field's reach (horizontal distance 1.5-2.5 m, dz 0.4-1.6 m, relative velocity 0 or +-1 m/s
along x or y). With several bundles (``--baseline BUNDLE``) it prints them side by side and
the ratio of the plan-state RMSE.

Run: .venv/bin/python benchmarks/model_fidelity.py runs/demo/train/gamma_4 [--baseline OTHER_BUNDLE]
Last line: ``model_fidelity peak_ratio_0p5=... peak_ratio_0p6=... rmse_plan_n=... far_n=...``
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
G_MPS2 = 9.81


def truth_force(rel_lower_to_upper_m: np.ndarray, upper_velocity_W_mps: np.ndarray, thrust_ratio: np.ndarray,
                vehicle, downwash) -> np.ndarray:
    """Mean downwash force (N, world) on a level lower vehicle with the upper one at ``p_lower + rel``.

    ``upper_velocity_W_mps`` (n, 3) sets the advection delay's shift of the source (dz / v_i ago).
    """
    from ndp_cli.sim.disturbances import downwash_mean_force

    rel = np.atleast_2d(rel_lower_to_upper_m)
    v_up = np.atleast_2d(upper_velocity_W_mps)
    s = np.broadcast_to(np.asarray(thrust_ratio, dtype=float), (len(rel),))
    v_ind = downwash.induced_velocity_mps * np.sqrt(np.maximum(s, 1e-3))
    delay = np.maximum(rel[:, 2], 0.0) / v_ind
    source = rel - v_up * delay[:, None]  # the upper vehicle's position delay ago, relative to the lower
    rotors = vehicle.rotor_positions_m  # (4, 3), body = world for a level vehicle
    point_minus_source = rotors[None, :, :] - source[:, None, :]
    f = 0.25 * downwash_mean_force(point_minus_source, s[:, None], vehicle.weight_n, downwash)
    return f.sum(axis=1)


def grid_points() -> np.ndarray:
    dz = np.linspace(0.4, 1.6, 13)
    dx = np.linspace(-1.0, 1.0, 21)
    X, Y, Z = np.meshgrid(dx, dx, dz, indexing="ij")
    return np.stack([X.ravel(), Y.ravel(), Z.ravel()], axis=-1)


def far_points() -> np.ndarray:
    """Relative states outside the field's horizontal reach (features: dp, dv)."""
    rows = []
    for r in (1.5, 1.75, 2.0, 2.5):
        for ang in np.linspace(0.0, 2 * np.pi, 16, endpoint=False):
            for dz in (0.4, 0.6, 1.0, 1.6):
                for dv in ((0, 0, 0), (1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0)):
                    rows.append([r * np.cos(ang), r * np.sin(ang), dz, *dv])
    return np.asarray(rows, dtype=float)


def plan_states(plan_path: Path, gating_radius_m: float, min_height_m: float):
    """Features (n, 6), the upper vehicle's world velocity (n, 3) and thrust ratio (n,) along the plan."""
    from ndp_cli.fly.path import FlightPath
    from ndp_cli.fly.plan import load_plan

    plan = load_plan(plan_path)
    paths = [FlightPath(plan, v) for v in plan.vehicles]
    t0, t1 = plan.pattern_window_s
    t = np.arange(t0, t1, 1.0 / plan.control_rate_hz)
    p = [path.derivative(t, 0) for path in paths]
    v = [path.derivative(t, 1) for path in paths]
    a = [path.derivative(t, 2) for path in paths]
    feats, v_up, ratio = [], [], []
    for ego in range(len(paths)):
        for other in range(len(paths)):
            if ego == other:
                continue
            dp, dv = p[other] - p[ego], v[other] - v[ego]
            gate = (np.hypot(dp[:, 0], dp[:, 1]) <= gating_radius_m) & (dp[:, 2] > min_height_m)
            if not gate.any():
                continue
            feats.append(np.hstack([dp[gate], dv[gate]]))
            v_up.append(v[other][gate])
            acc = a[other][gate] + np.array([0.0, 0.0, G_MPS2])
            ratio.append(np.linalg.norm(acc, axis=1) / G_MPS2)
    return np.vstack(feats), np.vstack(v_up), np.concatenate(ratio)


def score(bundle_path: Path, vehicle, downwash, plan) -> dict[str, float]:
    from ndp_cli.learn.bundle import load_bundle

    bundle = load_bundle(bundle_path)
    g = grid_points()
    xg = np.hstack([g, np.zeros_like(g)])
    truth_g = truth_force(g, np.zeros_like(g), 1.0, vehicle, downwash)
    err_g = bundle.predict(xg) - truth_g
    xp, v_up, ratio = plan
    truth_p = truth_force(xp[:, :3], v_up, ratio, vehicle, downwash)
    err_p = bundle.predict(xp) - truth_p
    out = {
        "rmse_grid_n": float(np.sqrt(np.mean(np.sum(err_g**2, axis=1)))),
        "rmse_plan_n": float(np.sqrt(np.mean(np.sum(err_p**2, axis=1)))),
        "rmse_plan_z_n": float(np.sqrt(np.mean(err_p[:, 2] ** 2))),
        "far_n": float(np.max(np.linalg.norm(bundle.predict(far_points()), axis=1))),
    }
    for dz in (0.5, 0.6, 1.0):
        axis = np.array([[0.0, 0.0, dz]])
        pred = float(bundle.predict(np.hstack([axis, np.zeros((1, 3))]))[0, 2])
        true = float(truth_force(axis, np.zeros((1, 3)), 1.0, vehicle, downwash)[0, 2])
        key = f"{dz:.1f}".replace(".", "p")
        out[f"pred_fz_{key}_n"], out[f"true_fz_{key}_n"], out[f"peak_ratio_{key}"] = pred, true, pred / true
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("bundle", type=Path, help="model bundle folder (ndp train output, e.g. runs/demo/train/gamma_4)")
    ap.add_argument("--baseline", type=Path, action="append", default=[], help="another bundle to print beside it")
    ap.add_argument("--plan", type=Path, default=ROOT / "pipelines" / "paper_experiment.toml")
    ap.add_argument("--scenario", type=Path, default=None, help="SITL scenario TOML (default: built-in)")
    ap.add_argument("--vehicle", type=Path, default=None, help="vehicle file (default: the paper's Table I)")
    args = ap.parse_args()

    from ndp_cli.fly.plan import load_plan
    from ndp_cli.model.vehicle import load_vehicle
    from ndp_cli.sim.scenario import load_scenario

    scenario = load_scenario(args.scenario)
    vehicle = load_vehicle(args.vehicle)
    downwash = scenario.disturbances.downwash
    gating = load_plan(args.plan).gating
    plan = plan_states(args.plan, gating.horizontal_radius_m, gating.min_height_m)
    print(f"plan states: {len(plan[0])} (gated: neighbour above by > {gating.min_height_m:g} m, "
          f"within {gating.horizontal_radius_m:g} m horizontally); grid: {len(grid_points())} points at dv = 0")
    rows = {str(b): score(b, vehicle, downwash, plan) for b in [args.bundle, *args.baseline]}
    keys = ["pred_fz_0p5_n", "true_fz_0p5_n", "peak_ratio_0p5", "pred_fz_0p6_n", "true_fz_0p6_n", "peak_ratio_0p6",
            "pred_fz_1p0_n", "true_fz_1p0_n", "peak_ratio_1p0", "rmse_grid_n", "rmse_plan_n", "rmse_plan_z_n",
            "far_n"]
    width = max(len(k) for k in keys)
    print(f"{'':{width}}  " + "  ".join(f"{Path(name).parent.parent.name + '/' + Path(name).name:>24}"
                                         for name in rows))
    for k in keys:
        print(f"{k:{width}}  " + "  ".join(f"{r[k]:>24.3f}" for r in rows.values()))
    main_row = rows[str(args.bundle)]
    for name in args.baseline:
        base = rows[str(name)]
        print(f"rmse_plan ratio {args.bundle} / {name}: {main_row['rmse_plan_n'] / base['rmse_plan_n']:.3f}")
    print(f"model_fidelity peak_ratio_0p5={main_row['peak_ratio_0p5']:.3f} "
          f"peak_ratio_0p6={main_row['peak_ratio_0p6']:.3f} rmse_plan_n={main_row['rmse_plan_n']:.3f} "
          f"far_n={main_row['far_n']:.3f}")


if __name__ == "__main__":
    main()
