"""The headline of the default demo, end to end (claims: run by the README's test command and CI).

The README's first command: a campaign designed from the experiment plan, labels, training, NMPC
against NDP-NMPC in the lockstep SITL, report. The model is learned from the campaign's logs only;
the SITL's mean field is read here, after the fact, to score it.

The margins stand against the spread measured on an AVX512 AMD EPYC over seeds 1-3 (the test flies seed 1), with
its own kernels, with torch's default ones (ATEN_CPU_CAPABILITY=default, as a CPU without AVX2) and in the
deterministic mode, beside the figures of an earlier machine (seeds 1-3: 88.5, 90.0, 90.7 %).
"""

import json
import math

import pytest


@pytest.mark.slow
@pytest.mark.claims
def test_default_demo_beats_the_paper_with_a_field_that_matches_the_air(tmp_path):
    from ndp_cli.model.bundle import load_bundle
    from ndp_cli.model.vehicle import load_vehicle
    from ndp_cli.pipeline.demo import PIPELINES, load_demo_options, run_demo
    from ndp_cli.plan.files import load_plan
    from ndp_cli.plan.states import plan_relative_states
    from ndp_cli.sim.fidelity import score_field
    from ndp_cli.sim.scenario import load_scenario

    options = load_demo_options(PIPELINES / "demo.toml", out=tmp_path / "demo")
    result = run_demo(options)
    c = result.comparison
    # the paper's 75.37 % z-RMSE reduction under downwash, as a mean over the demo's three rounds
    assert c["vehicle"] == "uav0" and c["baseline"] == "nmpc" and c["controller"] == "ndp-nmpc"
    assert c["reduction_pct"] >= 75.0, c  # measured 87.4-90.2 %
    assert c["reduction_min_pct"] >= 72.0, c  # every round (measured 87.0-89.7 %)
    demo = json.loads((tmp_path / "demo" / "demo.json").read_text())
    # the plan's relative states lie inside the training support: measured 0.932 (seed 1, with every kernel and
    # in the mode), 0.888 (seed 2) and 0.920 (seed 3), so at least 0.85
    assert demo["coverage"]["fraction"] >= 0.85
    # the learned field against the SITL's own mean field: the strong, narrow core is not washed out
    fid = score_field(load_bundle(tmp_path / "demo" / "train" / "gamma_4").predict, plan_relative_states(
        load_plan(options.plan)), load_vehicle(), load_scenario().disturbances.downwash)
    # measured 0.969-1.067 at 0.5 m and 0.947-1.145 at 0.6 m
    assert 0.85 <= fid.peak_ratio(0.5) <= 1.15 and 0.85 <= fid.peak_ratio(0.6) <= 1.15, fid
    # half of the earlier demo model's 1.211 N on the plan's states (measured 0.257-0.279 N)
    assert fid.rmse_plan_n <= 0.5 * 1.211, fid
    assert math.isfinite(fid.far_n)
    # the bundle's envelope (support fade, |F| bound) leaves every force the plan's gated states ask for as it is
    from ndp_cli.fly.plausibility import plan_features

    bundle = load_bundle(tmp_path / "demo" / "train" / "gamma_4")
    states = plan_features(load_plan(options.plan), list(range(len(load_plan(options.plan).vehicles))))
    assert len(states) and (bundle.predict(states) == bundle.predict_raw(states)).all()
    # beyond the paper: the network's prediction corrected online against nmpc and the reactive nmpc-observer
    s = result.summaries
    lower, upper = c["vehicle"], next(v for v in s["nmpc"]["vehicles"] if v != c["vehicle"])

    def mean(controller, vehicle=lower, key="all.z_m"):
        return s[controller]["vehicles"][vehicle]["over_rounds"][key]["mean"]

    # the floor in the default air, 90 %: measured 91.5-92.3 % over seeds 1-3 (own kernels) and 91.95 %
    # deterministic, 0.27-0.30 of nmpc-observer's z RMSE; the upper vehicle 0.115-0.116 of nmpc's
    assert result.comparisons["ndp-nmpc-adaptive vs nmpc"]["reduction_pct"] >= 90.0, result.comparisons
    assert mean("ndp-nmpc-adaptive") <= 0.5 * mean("nmpc-observer"), result.comparisons
    assert min(mean(k, upper, "all.xyz_m") for k in ("nmpc-observer", "ndp-nmpc-adaptive")) <= 0.5 * mean(
        "nmpc", upper, "all.xyz_m")  # the upper vehicle's unmodelled rotor drag
    for controller in ("nmpc-observer", "ndp-nmpc", "ndp-nmpc-adaptive"):  # measured 0.84-0.93, 0.16-0.22, 0.16-0.36
        # (the adaptive controller 0.20 at seed 1 with its gains following each pass)
        assert mean(controller, key="jump.jump_m") <= mean("nmpc", key="jump.jump_m"), controller
    assert s["ndp-nmpc-adaptive"]["adaptation_fallbacks"] == {lower: 0, upper: 0}
    # the discrepancy loop in flight: diagnose names the rotor drag of the campaign's flights, the labels are the
    # residual beyond it, and with it in their NMPC the upper vehicle's 3-D error falls by more than half
    d = result.diagnosis
    assert "rotor_drag" in d["verdict"] and "downwash" in d["verdict"], d
    drag = next(e for e in d["named"] if e["name"] == "rotor_drag")
    # the SITL's 0.4 N s/m (measured 0.404-0.411)
    assert 0.85 * 0.4 <= drag["parameters"]["d_xy_nspm"]["value"] <= 1.15 * 0.4
    for controller, vehicles in d["before_after"].items():  # measured 0.077-0.078 of it
        assert vehicles[upper]["xyz_m_after"] <= 0.5 * vehicles[upper]["xyz_m_before"], (controller, vehicles)
    # How long the stages take is a benchmark's figure, not this test's: on a shared 2-core machine under a load
    # of 7 to 13 they summed to 518-1308 s (the longest 164-492 s), so no bound here holds across machines.
    assert all(math.isfinite(t) and t > 0 for t in result.stage_wall_s.values())
