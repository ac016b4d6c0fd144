"""Degenerate labelling is an error, and the earlier labels stay as they were."""

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from benchmarks.scripted.flights import SyntheticFlightOptions, simulate_flight
from ndp_cli.cli import app
from ndp_cli.logs.ingest import ingest
from ndp_cli.logs.mavros_writer import write_mavros_log

runner = CliRunner()


@pytest.fixture(scope="module")
def flights(tmp_path_factory):
    """A 16 s two-vehicle flight ingested, and good labels from it."""
    from ndp_cli.model.vehicle import load_vehicle

    tmp = tmp_path_factory.mktemp("degenerate")
    flight = simulate_flight(load_vehicle(), SyntheticFlightOptions(duration_s=16.0, hover_s=4.0, sweep_period_s=8.0))
    ingest([write_mavros_log(tmp / "flight.mcap", flight.streams, "mcap")], tmp / "ingest")
    res = runner.invoke(app, ["label", str(tmp / "ingest"), "--out", str(tmp / "labels"), "--no-plots"])
    assert res.exit_code == 0, res.output
    return tmp


def _tree(folder):
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _copy_with(tmp, name, change):
    import shutil

    folder = tmp / name
    if not folder.exists():
        shutil.copytree(tmp / "ingest", folder)
        table = pd.read_parquet(folder / "flight.parquet")
        change(table)
        table.to_parquet(folder / "flight.parquet", index=False)
    return folder


def _refused(tmp, args, text):
    labels = tmp / "labels"
    before = _tree(labels)
    res = runner.invoke(app, ["label", *args, "--out", str(labels), "--no-plots"])
    assert res.exit_code == 2, res.output
    assert res.output.count("ERROR:") == 1 and text in res.output, res.output
    assert "Traceback" not in res.output and _tree(labels) == before


def test_all_nan_velocity_is_an_error_not_zero_samples(flights):
    """It exited 0 and wrote 0 samples over the good labels."""
    def nan_vz(t):
        t["vz_mps"] = np.nan

    folder = _copy_with(flights, "nan_vz", nan_vz)
    _refused(flights, [str(folder)], "field 'vz_mps': vehicle 'uav0': no finite value in vz_mps")


@pytest.mark.parametrize(("args", "text"), [
    (["--block-s", "0"], "field 'block_s': block length must be a positive number"),  # numpy warnings, exit 0
    (["--block-s", "-3"], "block length must be a positive number"),
    (["--block-s", "nan"], "block length must be a positive number"),
    (["--block-s", "100"], "the blocks split leaves no test rows"),  # one block: no test rows, exit 0
    (["--tau", "-0.1"], "field 'tau_s'"),
    (["--tau", "inf"], "field 'tau_s'"),
])
def test_bad_splits_are_errors(flights, args, text):
    _refused(flights, [str(flights / "ingest"), *args], text)
