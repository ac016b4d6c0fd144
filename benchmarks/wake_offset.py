"""Offline: networks given the neighbour's place dz / w ago as their horizontal input, against the paper's inputs.

    .venv/bin/ndp demo --scenario pipelines/air/narrow_jet.toml --out runs/nj --rounds 1   # a chain's labels
    .venv/bin/python benchmarks/wake_offset.py runs/nj/labels [--speeds 8 6 4] [--seeds 0 1 2]

A wake reaches the lower vehicle dz / w after it left the upper one (w: the speed at which it sinks), so where the
pair moves, the force at one relative state depends on their velocities. This trains the demo's network (γ = 4,
the fast schedule, focus weight 10; one torch thread) on the label table's train rows with the paper's inputs and,
for each wake speed w, with the horizontal relative position taken to first order at the neighbour's place then,
Δp_h - (max(Δz, 0) / w) (v_ego + Δv)_h (the label table's own velocity: nothing from the SITL's truth). It scores
each on the table's test rows: the MSE over all of them, the z MSE in the core (Δz 0.4-0.8 m, within 0.25 m), and
the mean z error there where the neighbour moves fast (over 0.8 m/s) and slowly (under 0.3 m/s). Nothing here
flies: it says whether an input of this form fits held-out data better, not what it does in flight.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from ndp_cli.learn.dataset import load_labels  # noqa: E402
from ndp_cli.learn.schedules import FAST  # noqa: E402
from ndp_cli.model.bundle import mlp_forward  # noqa: E402
from ndp_cli.model.wake import wake_features  # noqa: E402

GAMMA = 4.0
FOCUS_WEIGHT = 10.0


def _score(labels: str, wake_speed_mps: float | None, seed: int) -> dict:
    import torch

    from ndp_cli.learn.trainer import train_network

    torch.set_num_threads(1)
    data = load_labels(labels, inputs="air")
    w = math.inf if wake_speed_mps is None else wake_speed_mps  # inf: the paper's inputs
    fitted = dataclasses.replace(data, x_train=wake_features(data.x_train, w), x_test=wake_features(data.x_test, w))
    result = train_network(fitted, GAMMA, FAST.replace(focus_weight=FOCUS_WEIGHT), seed=seed, device="cpu")
    err = mlp_forward(result.weights, fitted.x_test) - fitted.y_test
    x = data.x_test
    core = (x[:, 2] > 0.4) & (x[:, 2] < 0.8) & (np.hypot(x[:, 0], x[:, 1]) < 0.25)
    speed = np.hypot(x[:, 6] + x[:, 3], x[:, 7] + x[:, 4])
    fast, slow = core & (speed > 0.8), core & (speed < 0.3)
    return {"w": wake_speed_mps, "seed": seed, "mse": float(np.mean(err**2)),
            "core_z_mse": float(np.mean(err[core, 2] ** 2)), "core": int(core.sum()),
            "fast_bias": float(np.mean(err[fast, 2])), "fast": int(fast.sum()),
            "slow_bias": float(np.mean(err[slow, 2])), "slow": int(slow.sum())}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("labels", help="a label folder or table (with the ego's velocity columns)")
    ap.add_argument("--speeds", nargs="+", type=float, default=[8.0, 6.0, 4.0], help="wake speeds w (m/s)")
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1])
    args = ap.parse_args()
    jobs = [(w, s) for s in args.seeds for w in [None, *args.speeds]]
    with ProcessPoolExecutor(2) as pool:
        rows = list(pool.map(_score, [args.labels] * len(jobs), *zip(*jobs, strict=True)))
    for r in rows:
        name = "paper inputs" if r["w"] is None else f"w = {r['w']:g} m/s"
        print(f"{name}, seed {r['seed']}: test MSE {r['mse']:.4f} N^2; core z MSE {r['core_z_mse']:.3f} N^2 "
              f"({r['core']} rows); core z error, neighbour fast {r['fast_bias']:+.3f} N ({r['fast']} rows), slow "
              f"{r['slow_bias']:+.3f} N ({r['slow']} rows)")
    for w in args.speeds:
        ratios = [next(r for r in rows if r["w"] == w and r["seed"] == s)["core_z_mse"]
                  / next(r for r in rows if r["w"] is None and r["seed"] == s)["core_z_mse"] for s in args.seeds]
        print(f"w = {w:g} m/s: core z MSE / the paper inputs' {np.round(ratios, 3).tolist()} by seed")


if __name__ == "__main__":
    main()
