"""Good artifacts of every stage, built once, for the bad-input table to damage and to write over."""

import json
import shutil
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "logs"))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "report"))

from ndp_cli import tables  # noqa: E402
from ndp_cli.cli import app  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]

CSV_MAP = """
[time]
column = "t"
[vehicle]
column = "id"
[fields]
""" + "\n".join(f'{c} = {{ column = "{c}" }}' for c in
                tables.POSITION + tables.VELOCITY + tables.QUATERNION + tables.BODY_RATE + tables.ROTOR_SPEED)


def _run(*args):
    res = CliRunner().invoke(app, [str(a) for a in args])
    assert res.exit_code == 0, res.output
    return res


@pytest.fixture(scope="session")
def world(tmp_path_factory):
    """Paths of good inputs and outputs: logs of every format, and one output folder per stage."""
    from synthetic import make_fly_run
    from ulog_fixture import write_ulog

    from benchmarks.scripted.flights import SyntheticFlightOptions, simulate_flight
    from ndp_cli.learn.synthetic import SyntheticOptions, write_synthetic_labels
    from ndp_cli.logs.mavros_writer import write_mavros_log
    from ndp_cli.model.vehicle import load_vehicle

    d = tmp_path_factory.mktemp("world")
    w = {"root": d}
    flight = simulate_flight(load_vehicle(), SyntheticFlightOptions(duration_s=16.0, hover_s=4.0, sweep_period_s=8.0))
    w["mcap"] = write_mavros_log(d / "logs" / "flight.mcap", flight.streams, "mcap")
    w["bag"] = write_mavros_log(d / "logs" / "flight.bag", flight.streams, "bag")
    w["ulg"] = write_ulog(d / "logs" / "uav0.ulg", flight.streams[0])
    _run("ingest", w["mcap"], "--out", d / "ingest")
    w["ingest"] = d / "ingest"
    table = pd.read_parquet(d / "ingest" / "flight.parquet")
    csv = table.rename(columns={"t_s": "t", "vehicle": "id"})
    w["csv"] = d / "logs" / "flight.csv"
    csv[["t", "id", *tables.POSITION, *tables.VELOCITY, *tables.QUATERNION, *tables.BODY_RATE,
         *tables.ROTOR_SPEED]].to_csv(w["csv"], index=False)
    w["csv_map"] = d / "logs" / "map.toml"
    w["csv_map"].write_text(CSV_MAP)
    _run("label", d / "ingest", "--out", d / "labels", "--no-plots")
    w["labels"] = d / "labels"
    w["train_labels"] = write_synthetic_labels(d / "train_labels", SyntheticOptions(n_passes=6, rate_hz=20.0))
    _run("train", w["train_labels"], "--gamma", "2", "--epochs", "2", "--hidden", "8,8", "--workers", "1",
         "--out", d / "train")
    w["train"] = d / "train"
    w["bundle"] = d / "train" / "gamma_2"
    w["fly_nmpc"] = make_fly_run(d / "fly_nmpc", "nmpc", [0.05, 0.06])
    w["fly_ndp"] = make_fly_run(d / "fly_ndp", "ndp-nmpc", [0.03, 0.04])
    _run("report", w["fly_nmpc"], w["fly_ndp"], "--out", d / "report")
    w["report"] = d / "report"
    w["plan"] = Path(shutil.copy(ROOT / "pipelines" / "paper_experiment.toml", d / "plan.toml"))
    w["vehicle"] = Path(shutil.copy(ROOT / "datasets" / "vehicles" / "paper_quad.toml", d / "vehicle.toml"))
    w["scenario"] = Path(shutil.copy(ROOT / "pipelines" / "sitl_default.toml", d / "scenario.toml"))
    w["loadcell"] = Path(shutil.copy(ROOT / "datasets" / "sysid" / "loadcell.csv", d / "loadcell.csv"))
    w["bifilar"] = Path(shutil.copy(ROOT / "datasets" / "sysid" / "bifilar_x.csv", d / "bifilar_x.csv"))
    grid = d / "grid.toml"
    grid.write_text(f'[sweep]\nname = "g"\nstage = "train"\n[sweep.fixed]\nlabels = "{w["train_labels"]}"\n'
                    '[sweep.grid]\ngamma = [2.0]\n')
    w["grid"] = grid
    # an ndp folder of another stage (a campaign-like folder: what ingest must not replace)
    w["foreign"] = d / "user_data"
    w["foreign"].mkdir()
    (w["foreign"] / "notes.txt").write_text("a user's notes")
    np.save(w["foreign"] / "array.npy", np.arange(3))
    json.dumps({k: str(v) for k, v in w.items()})
    from test_bad_inputs import tree

    w["snapshot"] = {k: tree(Path(v)) for k, v in w.items() if k != "root"}
    return w
