"""ndp diagnose on SITL data: ``ndp sitl collect`` -> ``ndp ingest`` -> ``diagnose``.

The workflow never reads the SITL's truth file; the SITL's strongest hidden effect over
the lower vehicle is its neighbour's downwash, and it rests on the floor before take-off
and after landing.
"""

import pytest

from ndp_cli.diagnose.stage import DiagnoseOptions, diagnose


def _campaign_flight(tmp_path_factory, duration_s, ports):
    from ndp_cli.logs.ingest import ingest
    from ndp_cli.sim.campaign import CampaignOptions, run_campaign

    root = tmp_path_factory.mktemp(f"sitl_{int(duration_s)}")
    res = run_campaign(root / "campaign", CampaignOptions(duration_s=duration_s, formats=("mcap",)), port_bases=ports)
    return ingest([res.logs["mcap"]], root / "flight").out


@pytest.fixture(scope="session")
def sitl_short(tmp_path_factory):
    return _campaign_flight(tmp_path_factory, 40.0, (15680, 15640))  # ~30 s wall on a loaded machine


def test_sitl_ground_contact_left_out(sitl_short, tmp_path):
    res = diagnose(sitl_short, None, tmp_path / "diag", options=DiagnoseOptions(figures=False))
    ex = res.summary["excluded_ground_contact"]
    # both vehicles rest on the floor before take-off and after landing: seconds of samples
    assert ex["by_reason"]["resting"] > 300 and ex["by_reason"]["floor_contact"] > 20
    before = res.summary["heldout"]["residual_before"]
    # the floor reaction is gone: near the ground the residual is of the order of the hover floor, not ~10 N
    assert before["near_ground"]["force_rms_n"] < 3 * before["hover"]["force_rms_n"]
    assert "ground contact" in (tmp_path / "diag" / "report.md").read_text()
    # with contact left in, the floor reaction swamps the residual
    raw = diagnose(
        sitl_short, None, tmp_path / "raw",
        options=DiagnoseOptions(figures=False, contact=type(DiagnoseOptions().contact)(enabled=False)),
    )
    assert raw.summary["heldout"]["residual_before"]["all"]["force_rms_n"] > 2 * before["all"]["force_rms_n"]


@pytest.mark.slow
@pytest.mark.xfail(
    strict=True,
    reason="force-only downwash kernel: where the SITL's field acts, its off-centre torque dominates the residual "
    "(best CV gain 4.5 % < 5 % on this campaign)",
)
def test_sitl_names_downwash_first(tmp_path_factory, tmp_path):
    flight = _campaign_flight(tmp_path_factory, 120.0, (15780, 15740))
    res = diagnose(flight, None, tmp_path / "diag", options=DiagnoseOptions(figures=False))
    assert res.named and res.named[0].name == "downwash"
    assert res.summary["heldout"]["residual_rms_fall"]["under_vehicle"] >= 0.5
