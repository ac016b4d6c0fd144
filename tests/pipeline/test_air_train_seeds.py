"""The air chain's training-seed spread: the flown γ trained again from other seeds with the chain's own options.

Seed 0 must give the chain's network bit for bit (the same labels and options), another seed another network,
and each is flown as NDP-NMPC and scored like the chain's (z RMSE per round, the prediction's timing against the
applied downwash, the plan-state fidelity).
"""

from __future__ import annotations

import math
import shutil

import numpy as np
import pytest


@pytest.mark.slow
def test_train_seeds_retrain_with_the_chains_options_and_fly_each(tmp_path):
    from ndp_cli.learn.schedules import FAST
    from ndp_cli.learn.sweep import TrainOptions, run_sweep
    from ndp_cli.learn.synthetic import SyntheticOptions, write_synthetic_labels
    from ndp_cli.model.vehicle import load_vehicle
    from ndp_cli.pipeline.air import AirOptions, _seed_run, lockstep_plan
    from ndp_cli.pipeline.demo import PIPELINES, load_demo_options
    from ndp_cli.plan.files import load_plan
    from ndp_cli.sim.mean_field import MeanField
    from ndp_cli.sim.scenario import load_scenario

    plan_path = lockstep_plan(PIPELINES / "paper_experiment.toml", tmp_path)
    options = AirOptions(out=tmp_path / "air", rounds=1, plan=plan_path, train_seeds=(0, 1))
    demo_opts = load_demo_options(options.config, out=options.out / "chain", plan=plan_path, gammas=options.gammas,
                                  fly_gamma=options.gammas[0])
    labels = write_synthetic_labels(tmp_path / "synthetic", SyntheticOptions(n_passes=10, rate_hz=30.0))
    shutil.copytree(labels, options.out / "chain" / "labels")
    chain_options = TrainOptions(gammas=options.gammas, coverage_plan=str(plan_path),
                                 schedule=FAST.replace(focus_weight=demo_opts.train_focus_weight))
    run_sweep(options.out / "chain" / "labels", options.out / "chain" / "train", chain_options)

    plan = load_plan(plan_path)
    field = MeanField(load_scenario(None), load_vehicle())
    lower = "uav0"
    index = [v.name for v in plan.vehicles].index(lower)
    runs = {k: _seed_run(k, options, demo_opts, plan, field, lower, index, lambda stage, msg: None)
            for k in options.train_seeds}

    weights = {k: np.load(options.out / f"train_seed{k}" / "gamma_4" / "model.npz") for k in options.train_seeds}
    chain = np.load(options.out / "chain" / "train" / "gamma_4" / "model.npz")
    assert all(np.array_equal(weights[0][name], chain[name]) for name in chain.files)
    assert not np.array_equal(weights[1]["W0"], chain["W0"])
    for run in runs.values():
        assert len(run["z_rounds_m"]) == 1 and 0.0 < run["z_m"] < 0.5
        assert run["z_m"] == pytest.approx(run["z_rounds_m"][0])
        assert math.isfinite(run["timing"]["correlation"]) and abs(run["timing"]["lead_s"]) <= 0.5
        assert run["fidelity"]["states"] > 100 and math.isfinite(run["fidelity"]["rmse_n"])
    assert runs[0]["z_m"] != runs[1]["z_m"]  # another network flies another flight
