"""Prediction beats reaction, and the adaptation holds when the air differs: a short demo chain, end to end.

A 150 s campaign designed from the plan, labels, γ = 4, one round per controller in the default scenario,
then one round of NMPC, NDP-NMPC and NDP-NMPC-adaptive with the true downwash 30 % stronger than in the
training air. The network is learned from the campaign's logs only. About two minutes, so marked slow.
"""

import json

import pytest


def _mean(summary, vehicle, key="all.z_m"):
    return summary["vehicles"][vehicle]["over_rounds"][key]["mean"]


@pytest.mark.slow
@pytest.mark.claims
def test_adaptive_prediction_beats_the_reactive_observer_and_holds_under_a_stronger_downwash(tmp_path):
    from ndp_cli.fly.options import FlyOptions
    from ndp_cli.fly.stage import fly
    from ndp_cli.fly.summary import compare
    from ndp_cli.pipeline.demo import PIPELINES, DemoOptions, run_demo

    result = run_demo(DemoOptions(out=tmp_path / "demo", campaign_s=150.0, rounds=1, gammas=(4.0,)))
    s = result.summaries
    lower = s["nmpc"]["lower_vehicle"]
    upper = next(v for v in s["nmpc"]["vehicles"] if v != lower)
    c = result.comparisons
    # Measured over seeds 1-3 with the machine's own (AVX512) kernels and seed 1 with the default ones (as a
    # machine without AVX2): 90.5, 90.5, 88.5 and 89.4 %; z RMSE 0.34, 0.34, 0.41 and 0.38 of nmpc-observer's;
    # with the gains following each pass (the default now), seed 1: 91.1 %, 0.32
    assert c["ndp-nmpc-adaptive vs nmpc"]["reduction_pct"] >= 85.0, c
    assert _mean(s["ndp-nmpc-adaptive"], lower) <= 0.5 * _mean(s["nmpc-observer"], lower), c  # beats reaction
    # the upper vehicle, disturbed only by the rotors' drag that no model holds: halved by the online estimates
    # (measured 0.21 of nmpc's 3-D RMSE with nmpc-observer, 0.11-0.12 with ndp-nmpc-adaptive, every seed and kernel)
    for controller in ("nmpc-observer", "ndp-nmpc-adaptive"):
        assert _mean(s[controller], upper, "all.xyz_m") <= 0.5 * _mean(s["nmpc"], upper, "all.xyz_m"), controller
    assert _mean(s["ndp-nmpc-adaptive"], lower, "jump.jump_m") <= _mean(s["nmpc"], lower, "jump.jump_m")  # 0.19-0.31x
    assert s["ndp-nmpc-adaptive"]["adaptation_fallbacks"] == {lower: 0, upper: 0}
    demo = json.loads((tmp_path / "demo" / "demo.json").read_text())
    assert set(demo["comparisons"]) == {"nmpc-observer vs nmpc", "ndp-nmpc vs nmpc", "ndp-nmpc-adaptive vs nmpc",
                                        "ndp-nmpc vs nmpc-observer", "ndp-nmpc-adaptive vs nmpc-observer"}
    report = json.loads((tmp_path / "demo" / "report" / "metrics.json").read_text())
    assert set(report["reductions_against"]) == {"fly_nmpc-observer"}
    assert "figures/adaptation.png" in report["figures"]

    # the same model in air 30 % stronger than it was trained in: the adaptation takes up the difference
    model = tmp_path / "demo" / "train" / "gamma_4"
    strong = {}
    for controller in ("nmpc", "ndp-nmpc", "ndp-nmpc-adaptive"):
        opts = FlyOptions(controller=controller, model=model if "ndp" in controller else None, rounds=1,
                          scenario=PIPELINES / "sitl_downwash_1.3.toml")
        res = fly(PIPELINES / "paper_experiment.toml", tmp_path / f"strong_{controller}", opts)
        assert res.ok, res.failure
        strong[controller] = res.summary
    adaptive = compare(strong["nmpc"], strong["ndp-nmpc-adaptive"])["reduction_pct"]
    plain = compare(strong["nmpc"], strong["ndp-nmpc"])["reduction_pct"]
    # measured (seeds 1-3, native kernels; seed 1, default kernels): adaptive 89.5, 89.0, 87.9, 88.6 %, plain
    # 82.0, 70.6, 77.7, 78.8 %: the adaptation 7.6 to 18.4 points ahead (seed 1 with the gains following each
    # pass: 90.5 % against 82.0 %)
    assert adaptive >= 85.0 and adaptive >= plain + 5.0, (adaptive, plain)
