"""The learned predictor ahead of the reactive baseline in air the project did not write (claims: run in CI).

The chain in three shapes of the SITL's family (``pipelines/air/``), each a short one: a 150 s campaign designed
from the plan, ingest, diagnose, labels beyond the augmented model, γ = 4, one round of NMPC, NMPC-observer,
NDP-NMPC and NDP-NMPC-adaptive, and one of NDP-NMPC fed the SITL's own mean field (the oracle). The network is
learned from the campaign's logs only; the truth is read after the flights, to score. The targets are the full
benchmark's (``benchmarks/air_family.py``): NDP-NMPC's z RMSE at most 1.1 times the oracle's and at most
NMPC-observer's, and NDP-NMPC-adaptive's at most 0.7 times NMPC-observer's. Measured at seed 1: trailing 1.41 cm
against the oracle's 1.61 cm and the observer's 4.58 cm (nmpc 15.39 cm; adaptive 1.63 cm, 0.36x the observer),
relative_speed 1.40 cm against 1.36 cm and 4.13 cm (nmpc 14.49 cm); 60 to 80 s a shape on two cores. In the narrow
jet, the family's hardest air, the adaptive target alone (NDP-NMPC misses the oracle's tenth there with the
benchmark's 300 s campaigns, see the README): measured 2.00 cm against the observer's 3.93 cm (0.51x; NDP-NMPC 2.32
cm, the oracle 2.31 cm, nmpc 17.68 cm). With the ``wake`` inputs (the neighbour's place when its wake left it, the
speed chosen from the labels: 6 m/s here) the narrow jet meets all three: measured NDP-NMPC 2.50 cm (1.08x the
oracle, 0.64x the observer), the adaptive controller 2.11 cm (0.54x); at seed 2 2.40 cm against the oracle's 2.93 cm.
"""

from __future__ import annotations

import json
import math

import pytest

SHAPES = ("trailing", "relative_speed")


@pytest.mark.slow
@pytest.mark.claims
@pytest.mark.parametrize("shape", SHAPES)
def test_ndp_nmpc_within_a_tenth_of_the_oracle_and_ahead_of_the_observer_in_other_air(shape, tmp_path):
    from ndp_cli.pipeline.air import AirOptions, lockstep_plan, run_air_chain
    from ndp_cli.pipeline.demo import PIPELINES

    scenario = PIPELINES / "air" / f"{shape}.toml"
    res = run_air_chain(AirOptions(out=tmp_path / "air", scenario=scenario, rounds=1, campaign_s=150.0,
                                   controllers=("nmpc", "nmpc-observer", "ndp-nmpc", "ndp-nmpc-adaptive"),
                                   plan=lockstep_plan(PIPELINES / "paper_experiment.toml", tmp_path)))
    z = res.z_m
    assert z["ndp-nmpc"] <= 1.1 * z["oracle"], z
    assert z["ndp-nmpc"] <= z["nmpc-observer"], z
    assert z["ndp-nmpc"] <= 0.25 * z["nmpc"], z  # and the paper's claim holds there too
    assert z["ndp-nmpc-adaptive"] <= 0.7 * z["nmpc-observer"], z
    demo = json.loads((tmp_path / "air" / "chain" / "demo.json").read_text())
    assert demo["air"]["shape"] == shape and demo["air"]["scenario"] == str(scenario)
    assert res.fidelity["states"] > 100 and 0.7 <= res.fidelity["peak_ratio"] <= 1.3, res.fidelity
    assert abs(res.timing["ndp-nmpc"]["lead_s"]) <= 0.1 and math.isfinite(res.timing["oracle"]["correlation"])


@pytest.mark.slow
@pytest.mark.claims
def test_ndp_nmpc_adaptive_within_seven_tenths_of_the_observer_in_the_narrow_jet(tmp_path):
    from ndp_cli.pipeline.air import AirOptions, lockstep_plan, run_air_chain
    from ndp_cli.pipeline.demo import PIPELINES

    flown = ("nmpc", "nmpc-observer", "ndp-nmpc", "ndp-nmpc-adaptive")
    res = run_air_chain(AirOptions(out=tmp_path / "air", scenario=PIPELINES / "air" / "narrow_jet.toml", rounds=1,
                                   campaign_s=150.0, controllers=flown,
                                   plan=lockstep_plan(PIPELINES / "paper_experiment.toml", tmp_path)))
    z = res.z_m
    assert z["ndp-nmpc-adaptive"] <= 0.7 * z["nmpc-observer"], z
    assert z["ndp-nmpc-adaptive"] <= 0.2 * z["nmpc"], z


@pytest.mark.slow
@pytest.mark.claims
def test_with_the_wake_inputs_ndp_nmpc_meets_every_target_in_the_narrow_jet(tmp_path):
    from ndp_cli.model.bundle import load_bundle
    from ndp_cli.pipeline.air import AirOptions, lockstep_plan, run_air_chain
    from ndp_cli.pipeline.demo import PIPELINES

    flown = ("nmpc", "nmpc-observer", "ndp-nmpc", "ndp-nmpc-adaptive")
    res = run_air_chain(AirOptions(out=tmp_path / "air", scenario=PIPELINES / "air" / "narrow_jet.toml", rounds=1,
                                   campaign_s=150.0, controllers=flown, inputs="wake",
                                   plan=lockstep_plan(PIPELINES / "paper_experiment.toml", tmp_path)))
    z = res.z_m
    assert z["ndp-nmpc"] <= 1.1 * z["oracle"], z
    assert z["ndp-nmpc"] <= z["nmpc-observer"], z
    assert z["ndp-nmpc-adaptive"] <= 0.7 * z["nmpc-observer"], z
    bundle = load_bundle(tmp_path / "air" / "chain" / "train" / "gamma_4")
    assert bundle.input_set == "wake" and bundle.meta["input_map"]["how"].startswith("chosen from the labels")
    demo = json.loads((tmp_path / "air" / "chain" / "demo.json").read_text())
    assert demo["train_inputs"] == "wake"
