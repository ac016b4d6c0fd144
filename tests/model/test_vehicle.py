import numpy as np
import pytest
from typer.testing import CliRunner

from ndp_cli.cli import app
from ndp_cli.errors import VehicleFileError
from ndp_cli.model.vehicle import DEFAULT_VEHICLE_PATH, load_vehicle

runner = CliRunner()


def test_paper_vehicle_figures(vehicle):
    assert abs(vehicle.thrust_to_weight - 4.31) <= 0.01
    assert vehicle.hover_rotor_speed_krpm == pytest.approx(11.5604, abs=1e-4)
    assert vehicle.hover_thrust_per_rotor_n == pytest.approx(1.5344 * 9.81 / 4)
    L = 0.1372 * np.sin(np.radians(45))
    r = 3.7611e-4 / 2.8158e-2
    G = np.array([[1, 1, 1, 1], [-L, L, L, -L], [-L, L, -L, L], [-r, -r, r, r]])
    np.testing.assert_allclose(vehicle.allocation_matrix, G, atol=1e-12)


def test_round_trip_through_toml(tmp_path, vehicle):
    changed = vehicle.replace(motor_time_constant_s=0.04, provenance={"motor_time_constant_s": {"source": "x"}})
    path = changed.save(tmp_path / "v.toml")
    assert load_vehicle(path) == changed


def test_vehicle_show_prints_thrust_to_weight():
    result = runner.invoke(app, ["vehicle", "show", str(DEFAULT_VEHICLE_PATH)])
    assert result.exit_code == 0, result.output
    assert "thrust/weight              4.31" in result.output


@pytest.mark.parametrize(
    "edit, key",
    [
        (lambda s: s.replace("mass_kg = 1.5344\n", ""), "body.mass_kg"),
        (lambda s: s.replace("mass_kg = 1.5344", "mass_kg = -1.5"), "body.mass_kg"),
        (lambda s: s.replace("speed_min_krpm = 2.6", "speed_min_krpm = 30.0"), "rotors.speed_min_krpm"),
        (lambda s: s.replace("[rotors]\n", "[rotors]\nk_x = 1.0\n"), "rotors.k_x"),
        (lambda s: "bogus = 1\n" + s, "bogus"),
        (lambda s: s.replace("[0.0094, 0.0134, 0.0145]", "[0.0094]"), "body.inertia_kgm2"),
    ],
)
def test_invalid_files_name_the_key(tmp_path, edit, key):
    bad = tmp_path / "bad.toml"
    bad.write_text(edit(DEFAULT_VEHICLE_PATH.read_text()))
    with pytest.raises(VehicleFileError, match=f"field '{key}'"):
        load_vehicle(bad)
    result = runner.invoke(app, ["vehicle", "show", str(bad)])
    assert result.exit_code == 2
    assert key in result.output and "Traceback" not in result.output
    assert len(result.output.strip().splitlines()) == 1
