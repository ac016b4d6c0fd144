import math
import re
import tomllib
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from ndp_cli.artifacts import sha256_file
from ndp_cli.cli import app
from ndp_cli.model.vehicle import DEFAULT_VEHICLE_PATH, load_vehicle
from ndp_cli.sysid.loadcell import LoadCellOptions, identify_loadcell, identify_loadcell_csv, plot_loadcell
from ndp_cli.sysid.recordings import simulate_loadcell, write_recording_csv

SHIPPED = Path(__file__).resolve().parents[2] / "datasets" / "sysid" / "loadcell.csv"
runner = CliRunner()


def test_shipped_recording_recovers_table_one(vehicle):
    result = identify_loadcell_csv(SHIPPED)
    assert result.k_t.value == pytest.approx(vehicle.k_t_n_per_krpm2, rel=0.01)
    assert result.k_q.value == pytest.approx(vehicle.k_q_nm_per_krpm2, rel=0.01)
    assert result.motor_time_constant_s == pytest.approx(0.05, rel=0.05)
    assert len(result.spinning) == 15 and sum(p.at_rest for p in result.plateaus) == 2
    assert result.k_t.r2 > 0.999 and result.k_q.r2 > 0.999


@pytest.mark.parametrize("spin", [1, -1])
def test_fresh_recording_other_seed_and_vehicle(vehicle, spin):
    other = vehicle.replace(k_t_n_per_krpm2=0.021, k_q_nm_per_krpm2=5.1e-4, motor_time_constant_s=0.03)
    frame = simulate_loadcell(other, seed=7, pair_spin=spin)
    if spin == 1:
        assert frame["torque_nm"].median() < 0  # a ccw pair turns the vehicle clockwise
    result = identify_loadcell(frame, LoadCellOptions(pair_spin=spin))
    assert result.k_t.value == pytest.approx(0.021, rel=0.01)
    assert result.k_q.value == pytest.approx(5.1e-4, rel=0.01)
    assert result.motor_time_constant_s == pytest.approx(0.03, rel=0.05)
    # The standard errors describe the scatter of the plateaus: the truth lies within a few of them.
    assert abs(result.k_t.value - 0.021) < 6 * result.k_t.standard_error + 1e-4 * 0.021


def test_tare_removes_bias_and_drift(vehicle):
    frame = simulate_loadcell(vehicle, seed=3).astype(float)
    frame["force_n"] += 0.4 + 0.01 * frame["t_s"]  # a large offset that drifts
    result = identify_loadcell(frame)
    assert result.tare_force_n[0] == pytest.approx(0.4, abs=0.1)
    assert result.tare_force_n[1] == pytest.approx(0.01, abs=0.003)
    assert result.k_t.value == pytest.approx(vehicle.k_t_n_per_krpm2, rel=0.01)
    untared = np.array(
        [
            p.force_n + result.tare_force_n[0] + result.tare_force_n[1] * (p.t_start_s + p.t_end_s) / 2
            for p in result.spinning
        ]
    )
    x = np.array([p.sum_sq_krpm2 for p in result.spinning])
    naive = float(x @ untared / (x @ x))
    assert abs(naive / vehicle.k_t_n_per_krpm2 - 1) > 0.01  # without the tare the fit would miss


def test_plot_writes_png(tmp_path):
    options = LoadCellOptions()
    from ndp_cli.sysid.loadcell import read_loadcell

    frame = read_loadcell(SHIPPED, options)
    result = identify_loadcell(frame, options)
    png = plot_loadcell(frame, result, tmp_path / "fit.png", options)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_cli_update_keeps_other_fields_and_records_provenance(tmp_path, vehicle):
    target = tmp_path / "quad.toml"
    target.write_bytes(DEFAULT_VEHICLE_PATH.read_bytes())
    png = tmp_path / "lc.png"
    result = runner.invoke(app, ["sysid", "loadcell", str(SHIPPED), "--update", str(target), "--out-png", str(png)])
    assert result.exit_code == 0, result.output
    assert "k_t (N/kRPM^2)" in result.output and png.is_file()
    updated = load_vehicle(target)
    assert updated.k_t_n_per_krpm2 == pytest.approx(vehicle.k_t_n_per_krpm2, rel=0.01)
    assert updated.k_t_n_per_krpm2 != vehicle.k_t_n_per_krpm2
    assert updated.motor_time_constant_s == pytest.approx(0.05, rel=0.05)
    kept = updated.replace(
        k_t_n_per_krpm2=vehicle.k_t_n_per_krpm2,
        k_q_nm_per_krpm2=vehicle.k_q_nm_per_krpm2,
        motor_time_constant_s=None,
    )
    for field in (
        "name",
        "description",
        "mass_kg",
        "gravity_mps2",
        "arm_length_m",
        "arm_angle_deg",
        "inertia_kgm2",
        "rotor_speed_min_krpm",
        "rotor_speed_max_krpm",
        "rotor_spin",
        "effects",
    ):
        assert getattr(kept, field) == getattr(vehicle, field), field
    assert updated.provenance["mass_kg"] == "paper Table I"
    record = tomllib.loads(target.read_text())["provenance"]["k_t_n_per_krpm2"]
    assert record["input_sha256"] == sha256_file(SHIPPED)
    assert record["source"] == "ndp sysid loadcell"
    assert record["r2"] > 0.999 and math.isclose(record["standard_error"], record["standard_error"])
    assert record["date_utc"][:2] == "20" and record["n_plateaus"] == 15
    assert "motor_time_constant_s" in updated.provenance


def test_cli_column_names_are_options(tmp_path, vehicle):
    frame = simulate_loadcell(vehicle, seed=11).rename(columns={"rpm_a": "esc1_rpm", "torque_nm": "mz"})
    csv = write_recording_csv(frame, tmp_path / "renamed.csv")
    result = runner.invoke(
        app,
        [
            "sysid",
            "loadcell",
            str(csv),
            "--rpm-a-column",
            "esc1_rpm",
            "--torque-column",
            "mz",
            "--out-png",
            str(tmp_path / "x.png"),
        ],
    )
    assert result.exit_code == 0, result.output
    k_t = float(re.search(r"k_t \(N/kRPM\^2\)\s+(\S+)", result.output).group(1))
    k_q = float(re.search(r"k_q \(N m/kRPM\^2\)\s+(\S+)", result.output).group(1))
    assert k_t == pytest.approx(vehicle.k_t_n_per_krpm2, rel=0.01)
    assert k_q == pytest.approx(vehicle.k_q_nm_per_krpm2, rel=0.01)
