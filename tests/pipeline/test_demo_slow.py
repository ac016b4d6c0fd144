"""The whole demo chain (campaign -> ingest -> label -> train -> fly both -> report); minutes, so marked slow."""

import json

import pytest


@pytest.mark.slow
def test_demo_chain_end_to_end(tmp_path):
    from typer.testing import CliRunner

    from ndp_cli.cli import app

    out = tmp_path / "demo"
    r = CliRunner().invoke(app, ["demo", "--out", str(out), "--campaign-s", "60", "--rounds", "1"])
    assert r.exit_code == 0, r.output
    for sub in ("campaign", "flight", "labels", "train/gamma_4", "train/gamma_0", "fly_nmpc", "fly_ndp-nmpc",
                "report/index.html", "report/report.md", "report/metrics.json", "demo.json"):
        assert (out / sub).exists(), sub
    demo = json.loads((out / "demo.json").read_text())
    c = demo["comparison"]
    assert c["vehicle"] == "uav0" and c["gamma"] == 4.0
    assert c["mean_m"] < c["baseline_mean_m"]  # the prediction helps, even from a one-minute campaign
    assert "report:" in r.output and "reduction" in r.output
