"""Training on the real output of ``ndp label`` (a simulated flight through ingest and label)."""

import json

import pytest
from typer.testing import CliRunner

from ndp_cli.cli import app


@pytest.mark.slow
def test_train_reads_label_stage_output(tmp_path):
    from benchmarks.scripted.flights import SyntheticFlightOptions, simulate_flight
    from ndp_cli.labels.label import LabelOptions, label
    from ndp_cli.logs.ingest import ingest
    from ndp_cli.logs.mavros_writer import write_mavros_log
    from ndp_cli.model.vehicle import load_vehicle

    flight = simulate_flight(load_vehicle(), SyntheticFlightOptions(duration_s=16.0, hover_s=4.0, sweep_period_s=8.0))
    log = write_mavros_log(tmp_path / "flight.mcap", flight.streams, "mcap")
    ingest([log], tmp_path / "ingest")
    label(tmp_path / "ingest", tmp_path / "labels", options=LabelOptions(plots=False, split="random"))
    res = CliRunner().invoke(
        app,
        [
            "train",
            str(tmp_path / "labels"),
            "--gamma",
            "4",
            "--out",
            str(tmp_path / "m"),
            "--epochs",
            "2",
            "--hidden",
            "16,16",
            "--workers",
            "1",
        ],
    )
    assert res.exit_code == 0, res.output
    metrics = json.loads((tmp_path / "m" / "metrics.json").read_text())
    assert metrics["labels"]["path"].endswith("labels.parquet")
    assert metrics["results"][0]["test"]["mse"] > 0
