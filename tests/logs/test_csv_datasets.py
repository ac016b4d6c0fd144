"""The shipped example CSV logs (datasets/csv): they ingest with their map and vehicle file alone, the
small vehicle's labels under its neighbour agree with its accelerometer, and the generator makes them."""

import json
import shlex
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from ndp_cli import tables
from ndp_cli.cli import app
from ndp_cli.labels.differentiate import tustin_derivative
from ndp_cli.labels.forces import rotor_thrusts_n
from ndp_cli.model.frames import E_Z, quat_rotate
from ndp_cli.model.vehicle import load_vehicle

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT / "datasets" / "csv"
runner = CliRunner()


def _card_commands(card: Path) -> list[list[str]]:
    """The ``ndp`` commands of a card's shell block, as arguments."""
    text = card.read_text()
    return [shlex.split(line)[1:] for line in text.splitlines() if line.startswith("ndp ")]


@pytest.fixture(scope="module")
def small_quad(tmp_path_factory, monkeypatch_module):
    tmp = tmp_path_factory.mktemp("small_quad")
    monkeypatch_module.chdir(ROOT)  # the card's paths are relative to the repository
    commands = _card_commands(DATA / "small_quad" / "CARD.md")
    assert [c[0] for c in commands] == ["ingest", "label"]
    out = {}
    for args in commands:
        args = [str(tmp / Path(a).name) if a.startswith("runs/") else a for a in args]
        res = runner.invoke(app, args)
        assert res.exit_code == 0, res.output
        out[args[0]] = res.output
    return tmp, out


@pytest.fixture(scope="module")
def monkeypatch_module():
    mp = pytest.MonkeyPatch()
    yield mp
    mp.undo()


def _lowpass(t_s: np.ndarray, x: np.ndarray, tau_s: float) -> np.ndarray:
    """The labels' zero-phase low-pass: d/dt of the trapezoidal integral through s / (tau s + 1)."""
    integral = np.concatenate([np.zeros((1, x.shape[1])), np.cumsum(0.5 * (x[1:] + x[:-1]) * np.diff(t_s)[:, None],
                                                                     axis=0)])
    return tustin_derivative(t_s, integral, tau_s=tau_s, zero_phase=True).values


def test_small_vehicle_labels_below_the_neighbour_agree_with_the_accelerometer(small_quad):
    """Within 15 %: f_d from the velocity (the labels) and from the IMU, m a - R f_c e_z, of the same table."""
    tmp, out = small_quad
    assert "cf1: 3000 rows" in out["ingest"] and "thrust from rotor thrust (csv)" in out["ingest"]
    vehicle = load_vehicle(DATA / "small_quad" / "vehicle.toml")
    m = json.loads((tmp / "labels" / "manifest.json").read_text())
    assert m["bias"]["cf1"]["samples"] > 500  # hover found at 0.5 m (the paper's 0.5 m minimum would not)
    labels = pd.read_parquet(tmp / "labels" / "labels.parquet")
    mine = labels[labels.vehicle == "cf1"]
    below = mine[(np.hypot(mine.dpx_m, mine.dpy_m) < 0.05) & (mine.dpz_m > 0.1)]
    far = mine[np.hypot(mine.dpx_m, mine.dpy_m) > 0.45]
    assert len(below) >= 30 and len(far) > 500
    table = pd.read_parquet(tmp / "flight" / "flight.parquet")
    rows = table[table.vehicle == "cf1"].set_index("t_s")
    f_c = rotor_thrusts_n(rows, vehicle).sum(axis=1)
    a_B = rows[list(tables.SPECIFIC_FORCE)].to_numpy()
    imu = quat_rotate(rows[list(tables.QUATERNION)].to_numpy(), vehicle.mass_kg * a_B - f_c[:, None] * E_Z)
    filtered = pd.DataFrame(_lowpass(rows.index.to_numpy(), imu, m["differentiator"]["tau_s"]["cf1"]),
                            index=rows.index)
    raw = pd.DataFrame(imu, index=rows.index)
    label_fz = below.fdz_n.mean()
    for residual, tolerance in ((filtered, 0.05), (raw, 0.15)):
        imu_fz = residual.reindex(below.t_s)[2].mean() - residual.reindex(far.t_s)[2].mean()
        assert label_fz < -0.1 * vehicle.weight_n  # the downwash is there: over 10 % of the weight
        assert abs(label_fz - imu_fz) <= tolerance * abs(imu_fz), (label_fz, imu_fz)


def test_px4_export_ingests_labels_and_passes_the_rotor_check(tmp_path, monkeypatch):
    monkeypatch.chdir(ROOT)
    commands = _card_commands(DATA / "px4_export" / "CARD.md")
    assert [c[0] for c in commands] == ["ingest", "label", "vehicle"]
    outputs = []
    for args in commands:
        args = [str(tmp_path / Path(a).name) if a.startswith("runs/") else a for a in args]
        res = runner.invoke(app, args)
        assert res.exit_code == 0, res.output
        outputs.append(res.output)
    table = pd.read_parquet(tmp_path / "flight" / "flight.parquet")
    assert {*tables.ROTOR_THRUST, *tables.SETPOINT} <= set(table.columns) and "rotor1_krpm" not in table.columns
    assert np.all(table.cmd_thrust.between(0.05, 0.95))
    labels = pd.read_parquet(tmp_path / "labels" / "labels.parquet")
    assert list(labels.columns) == list(tables.LABEL_SINGLE_COLUMNS)  # one vehicle: no pair features
    assert "consistent with the flight" in outputs[2]


def test_the_generator_makes_the_shipped_files(tmp_path):
    """Regenerated from the SITL, the logs match the shipped ones (the SITL is deterministic). After a change of
    the SITL or its position pilot this fails: regenerate them with datasets/csv/generate.py."""
    sys.path.insert(0, str(DATA))
    try:
        import generate
    finally:
        sys.path.remove(str(DATA))
    written = generate.generate(tmp_path)
    for path in written:
        shipped = pd.read_csv(DATA / path.relative_to(tmp_path))
        made = pd.read_csv(path)
        assert list(made.columns) == list(shipped.columns)
        np.testing.assert_allclose(made.to_numpy(float), shipped.to_numpy(float), rtol=1e-5, atol=1e-6,
                                   err_msg=str(path))
