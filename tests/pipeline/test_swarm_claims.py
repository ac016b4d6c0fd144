"""The 3-vehicle stack end to end (issue 19's headline): every vehicle under another, NDP-NMPC against NMPC.

A cover campaign of three vehicles designed from the stack plan, labels for every ordered pair, training on
the sum over each ego sample's neighbours, NMPC and NDP-NMPC three rounds each in the lockstep SITL. The
model is learned from the campaign's logs only; nothing reads the SITL's truth.
"""

import json

import pytest


@pytest.mark.slow
@pytest.mark.claims
def test_every_vehicle_under_another_gets_three_quarters_of_its_z_error_removed(tmp_path):
    from ndp_cli.pipeline.swarm import SwarmOptions, run_swarm

    result = run_swarm(SwarmOptions(out=tmp_path / "swarm"))
    by_vehicle = {c["vehicle"]: c for c in result.comparisons}
    assert set(by_vehicle) == {"uav0", "uav1"}  # the lowest under two, the middle one under the top one
    for name, c in by_vehicle.items():
        assert c["baseline"] == "nmpc" and c["controller"] == "ndp-nmpc"
        assert c["reduction_pct"] >= 75.0, (name, c)
        assert c["reduction_min_pct"] >= 70.0, (name, c)  # every round
    top = result.summaries["nmpc"]["vehicles"]["uav2"]["over_rounds"]["zone_fraction"]["mean"]
    assert top == 0.0  # nothing above the top one
    metrics = json.loads((tmp_path / "swarm" / "train" / "metrics.json").read_text())
    assert metrics["results"][0]["neighbours"] == "sum"
    report = json.loads((tmp_path / "swarm" / "report" / "metrics.json").read_text())
    assert {h["vehicle"] for h in report["headline"]} == {"uav0", "uav1"}
