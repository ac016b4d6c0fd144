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
from ndp_cli.sysid.bifilar import BifilarOptions, bifilar_inertia_kgm2, identify_bifilar, identify_bifilar_csv
from ndp_cli.sysid.recordings import bifilar_natural_frequency_radps, simulate_bifilar, write_recording_csv

DATA = Path(__file__).resolve().parents[2] / "datasets" / "sysid"
SETUP = {"wire_separation_m": 0.25, "wire_length_m": 1.0}  # as in datasets/sysid/CARD.md
runner = CliRunner()
RESOLUTION = {"t_s": 1e-5, "rpm_a": 1, "rpm_b": 1, "force_n": 1e-4, "torque_nm": 1e-5, "rate_radps": 1e-5}


def test_formula_inverts_the_pendulum_frequency():
    wn = bifilar_natural_frequency_radps(0.0123, 1.7, 9.81, 0.3, 0.8)
    assert bifilar_inertia_kgm2(2 * math.pi / wn, 1.7, 9.81, 0.3, 0.8) == pytest.approx(0.0123, rel=1e-12)
    # Hand check: m g T^2 D^2 / (16 pi^2 L) with T = 1 s.
    assert bifilar_inertia_kgm2(1.0, 1.0, 9.81, 0.2, 1.0) == pytest.approx(9.81 * 0.04 / (16 * math.pi**2))


@pytest.mark.parametrize("axis", ["x", "y", "z"])
def test_shipped_recordings_recover_table_one(vehicle, axis):
    options = BifilarOptions(axis, vehicle.mass_kg, gravity_mps2=vehicle.gravity_mps2, **SETUP)
    result = identify_bifilar_csv(DATA / f"bifilar_{axis}.csv", options)
    assert result.inertia_kgm2 == pytest.approx(vehicle.inertia_kgm2["xyz".index(axis)], rel=0.02)
    assert result.n_periods > 10
    assert result.damping_ratio == pytest.approx(0.015, rel=0.1)


@pytest.mark.parametrize("axis", ["x", "y", "z"])
def test_fresh_recording_other_seed_setup_and_drift(vehicle, axis):
    other = vehicle.replace(inertia_kgm2=(0.02, 0.031, 0.045))
    frame = simulate_bifilar(other, axis, seed=99, mass_kg=2.0, wire_separation_m=0.4, wire_length_m=1.5)
    frame["rate_radps"] += 0.05 + 0.004 * frame["t_s"]  # a gyro bias drifting fast
    result = identify_bifilar(frame, BifilarOptions(axis, 2.0, 0.4, 1.5, gravity_mps2=vehicle.gravity_mps2))
    assert result.inertia_kgm2 == pytest.approx(other.inertia_kgm2["xyz".index(axis)], rel=0.02)
    assert result.bias_drift_radps2 == pytest.approx(0.004, abs=0.002)


def test_standard_error_matches_the_scatter_over_seeds(vehicle):
    options = BifilarOptions("y", vehicle.mass_kg, gravity_mps2=vehicle.gravity_mps2, **SETUP)
    fits = [identify_bifilar(simulate_bifilar(vehicle, "y", seed=s, **SETUP), options) for s in range(24)]
    estimates = np.array([f.inertia_kgm2 for f in fits])
    se = float(np.mean([f.inertia_se_kgm2 for f in fits]))
    assert 0.5 < float(np.std(estimates, ddof=1)) / se < 2.0
    assert abs(float(np.mean(estimates)) - vehicle.inertia_kgm2[1]) < 4 * se


def test_cli_updates_each_axis_keeping_the_rest(tmp_path, vehicle):
    target = tmp_path / "quad.toml"
    target.write_bytes(DEFAULT_VEHICLE_PATH.read_bytes())
    # A vehicle file that differs from Table I, so "kept" is told apart from "recomputed".
    load_vehicle(target).replace(inertia_kgm2=(0.5, 0.6, 0.7), k_t_n_per_krpm2=0.03).save(target)
    before = load_vehicle(target)
    outputs = {}
    for axis in ("z", "x"):
        result = runner.invoke(
            app,
            [
                "sysid",
                "bifilar",
                str(DATA / f"bifilar_{axis}.csv"),
                "--axis",
                axis,
                "--mass-kg",
                "1.5344",
                "--wire-separation-m",
                "0.25",
                "--wire-length-m",
                "1.0",
                "--update",
                str(target),
                "--out-png",
                str(tmp_path / f"{axis}.png"),
            ],
        )
        assert result.exit_code == 0, result.output
        outputs[axis] = result.output
        assert (tmp_path / f"{axis}.png").is_file()
    after = load_vehicle(target)
    assert after.inertia_kgm2[0] == pytest.approx(0.0094, rel=0.02)
    assert after.inertia_kgm2[1] == 0.6
    assert after.inertia_kgm2[2] == pytest.approx(0.0145, rel=0.02)
    a, b = after.to_dict(), before.to_dict()
    for d in (a, b):
        del d["body"]["inertia_kgm2"], d["provenance"]["inertia_kgm2"]
    assert a == b  # every other field and provenance entry as it was
    shown = float(re.search(r"I_xx \(kg m\^2\)\s+(\S+)", outputs["x"]).group(1))
    assert shown == pytest.approx(after.inertia_kgm2[0], rel=1e-5)
    prov = tomllib.loads(target.read_text())["provenance"]["inertia_kgm2"]
    assert prov["y"] == "paper Table I (bifilar pendulum)"
    assert prov["x"]["input_sha256"] == sha256_file(DATA / "bifilar_x.csv")
    assert prov["z"]["input_sha256"] == sha256_file(DATA / "bifilar_z.csv")
    assert prov["x"]["source"] == "ndp sysid bifilar" and prov["x"]["wire_length_m"] == 1.0
    assert prov["x"]["gravity_mps2"] == 9.81 and prov["z"]["n_periods"] > 10
    assert after.provenance["mass_kg"] == "paper Table I"


def test_cli_gravity_comes_from_the_vehicle_file(tmp_path, vehicle):
    target = tmp_path / "moon.toml"
    vehicle.replace(gravity_mps2=1.62).save(target)
    frame = simulate_bifilar(vehicle.replace(gravity_mps2=1.62), "x", seed=5, **SETUP)
    csv = write_recording_csv(frame, tmp_path / "moon_x.csv")
    args = [
        "sysid",
        "bifilar",
        str(csv),
        "--axis",
        "x",
        "--mass-kg",
        str(vehicle.mass_kg),
        "--wire-separation-m",
        "0.25",
        "--wire-length-m",
        "1.0",
        "--out-png",
        str(tmp_path / "m.png"),
    ]
    assert runner.invoke(app, [*args, "--update", str(target)]).exit_code == 0
    assert load_vehicle(target).inertia_kgm2[0] == pytest.approx(0.0094, rel=0.02)


def test_shipped_files_are_what_the_generator_writes(tmp_path):
    import importlib.util

    import pandas as pd

    spec = importlib.util.spec_from_file_location("generate_sysid", DATA / "generate.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert module.BIFILAR_SETUP == SETUP
    for path in module.generate(tmp_path):
        fresh, shipped = pd.read_csv(path), pd.read_csv(DATA / path.name)
        assert list(fresh.columns) == list(shipped.columns) and len(fresh) == len(shipped)
        # Equal up to the last rounded digit (libraries may differ in the last bit).
        for column in fresh.columns:
            step = RESOLUTION[column]
            np.testing.assert_allclose(fresh[column], shipped[column], rtol=0, atol=1.01 * step, err_msg=column)


def test_noisy_gyro_with_wandering_bias(vehicle):
    """Ten times the gyro noise and a bias that wanders (not a line): the period still holds."""
    frame = simulate_bifilar(vehicle, "z", seed=8, **SETUP)
    rng = np.random.default_rng(8)
    frame["rate_radps"] += rng.normal(0.0, 0.1, len(frame)) + 0.1 * np.sin(0.1 * frame["t_s"])
    result = identify_bifilar(frame, BifilarOptions("z", vehicle.mass_kg, gravity_mps2=vehicle.gravity_mps2, **SETUP))
    assert result.inertia_kgm2 == pytest.approx(vehicle.inertia_kgm2[2], rel=0.02)
    assert abs(result.inertia_kgm2 - vehicle.inertia_kgm2[2]) < 5 * result.inertia_se_kgm2 + 1e-5 * 0.0145
