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


# --- rotor geometry per ESC index --------------------------------------------------------------

L45 = 0.1372 * np.sqrt(0.5)
# ESC order front-left, front-right, rear-right, rear-left (a common flight-controller order)
FLFR_ROTORS = (
    f"positions_m = [[{L45}, {L45}, 0.0], [{L45}, {-L45}, 0.0], [{-L45}, {-L45}, 0.0], [{-L45}, {L45}, 0.0]]\n"
    "spin = [-1, 1, -1, 1]"
)


def vehicle_text(rotors: str = FLFR_ROTORS) -> str:
    """The paper vehicle with the arm shorthand replaced by explicit ``[rotors]`` positions and spins."""
    text = DEFAULT_VEHICLE_PATH.read_text()
    lines = [ln for ln in text.splitlines() if not ln.startswith(("arm_length_m =", "arm_angle_deg ="))]
    return "\n".join(lines).replace("spin = [1, 1, -1, -1]", rotors) + "\n"


def test_declared_rotor_order_gives_the_closed_form_allocation(tmp_path):
    """ESC order FL, FR, RR, RL: G's columns are the quad-X rotors in that order (hand-written)."""
    path = tmp_path / "flfr.toml"
    path.write_text(vehicle_text())
    v = load_vehicle(path)
    L, r = L45, 3.7611e-4 / 2.8158e-2
    # tau_x = y f, tau_y = -x f, tau_z = -spin r f
    G = np.array([[1, 1, 1, 1], [L, -L, -L, L], [-L, -L, L, L], [r, -r, r, -r]])
    np.testing.assert_allclose(v.allocation_matrix, G, atol=1e-12)
    assert v.arm_length_m == pytest.approx(0.1372) and v.arm_angle_deg == pytest.approx(45.0)
    # the same four rotors as the PX4 quad X default, in another order
    px4 = load_vehicle()
    perm = [2, 0, 3, 1]  # FL is PX4's 3, FR its 1, RR its 4, RL its 2
    np.testing.assert_allclose(v.allocation_matrix, px4.allocation_matrix[:, perm], atol=1e-12)
    assert load_vehicle(v.save(tmp_path / "again.toml")) == v
    assert "positions_m" in v.to_toml() and "arm_length_m =" not in v.to_toml().split("[provenance]")[0]


def test_vehicle_show_prints_the_layout_and_writes_a_top_view(tmp_path):
    path = tmp_path / "flfr.toml"
    path.write_text(vehicle_text())
    png = tmp_path / "layout.png"
    result = runner.invoke(app, ["vehicle", "show", str(path), "--png", str(png)])
    assert result.exit_code == 0, result.output
    lines = [ln for ln in result.output.splitlines() if ln.strip().startswith("ESC ")]
    assert [ln.split()[-2:] for ln in lines] == [["front-left", "cw"], ["front-right", "ccw"], ["rear-right", "cw"],
                                                 ["rear-left", "ccw"]]
    assert png.stat().st_size > 5_000


@pytest.mark.parametrize(
    "rotors, key, message",
    [
        (FLFR_ROTORS.replace(f", [{-L45}, {L45}, 0.0]]", "]"), "rotors.positions_m", "3 positions for 4 spins"),
        ("positions_m = [[0.1, 0.0], [0, 0.1, 0], [-0.1, 0, 0], [0, -0.1, 0]]\nspin = [1, -1, 1, -1]",
         "rotors.positions_m", "list of \\[x, y, z\\] hub positions"),
        ("positions_m = [[0.1, 0, 0], [0.2, 0, 0], [-0.1, 0, 0], [-0.2, 0, 0]]\nspin = [1, -1, 1, -1]",
         "rotors.positions_m", "no roll torque"),
        ("positions_m = [[0.1, 0.1, 0], [0.1, -0.1, 0], [-0.1, -0.1, 0], [-0.1, 0.1, 0]]\nspin = [1, 1, -1, -1]",
         "rotors.positions_m", "singular"),
        ("positions_m = [[0.1, 0.1, 0], [0.1, -0.1, 0], [-0.1, -0.1, 0], [-0.1, 0.1, 0]]\nspin = [1, 1, 1, -1]",
         "rotors.spin", "two rotors of each spin"),
        ("positions_m = [[0.1, 0.1, 0], [0.1, -0.1, 0], [-0.1, -0.1, 'a'], [-0.1, 0.1, 0]]\nspin = [1, -1, 1, -1]",
         "rotors.positions_m", "finite number"),
    ],
)
def test_bad_rotor_layouts_name_the_field(tmp_path, rotors, key, message):
    bad = tmp_path / "bad.toml"
    bad.write_text(vehicle_text(rotors))
    with pytest.raises(VehicleFileError, match=f"field '{key}': .*{message}"):
        load_vehicle(bad)
    result = runner.invoke(app, ["vehicle", "show", str(bad)])
    assert result.exit_code == 2 and len(result.output.strip().splitlines()) == 1
    assert result.output.startswith(f"ERROR: {bad}: field '{key}'")


def test_positions_and_arm_shorthand_together_or_neither(tmp_path):
    both = tmp_path / "both.toml"
    both.write_text(DEFAULT_VEHICLE_PATH.read_text().replace("spin = [1, 1, -1, -1]", FLFR_ROTORS))
    with pytest.raises(VehicleFileError, match="field 'body.arm_length_m': give either rotors.positions_m"):
        load_vehicle(both)
    neither = tmp_path / "neither.toml"
    neither.write_text(vehicle_text("spin = [1, 1, -1, -1]"))
    with pytest.raises(VehicleFileError, match="field 'body.arm_length_m': missing key .*rotors.positions_m"):
        load_vehicle(neither)


THRUST_CURVE = "\n[thrust_curve]\nmax_thrust_n = 0.16\nthr_mdl_fac = 0.3\nreference_voltage_v = 4.2\n"


def test_thrust_curve_is_px4s_model(tmp_path):
    path = tmp_path / "tc.toml"
    path.write_text(DEFAULT_VEHICLE_PATH.read_text().split("[provenance]")[0] + THRUST_CURVE)
    v = load_vehicle(path)
    tc = v.thrust_curve
    u = np.array([0.0, 0.25, 0.5, 1.0])
    np.testing.assert_allclose(tc.thrust_n(u), 0.16 * (0.7 * u + 0.3 * u * u))  # T_max ((1 - f) u + f u^2)
    np.testing.assert_allclose(tc.thrust_n([[1.0, 0.5]], [3.7]), [[0.16 * (3.7 / 4.2) ** 2, 0.16 * 0.5 * 0.85
                                                                    * (3.7 / 4.2) ** 2]])
    assert load_vehicle(v.save(tmp_path / "again.toml")) == v


@pytest.mark.parametrize(
    "table, key",
    [
        ("[thrust_curve]\nthr_mdl_fac = 0.3\n", "thrust_curve.max_thrust_n"),
        ("[thrust_curve]\nmax_thrust_n = 1.0\nthr_mdl_fac = 1.5\n", "thrust_curve.thr_mdl_fac"),
        ("[thrust_curve]\nmax_thrust_n = 1.0\nvoltage_exponent = 2.0\n", "thrust_curve.voltage_exponent"),
        ("[thrust_curve]\nmax_thrust_n = 1.0\noutput_min = 1000.0\n", "thrust_curve.output_max"),
        ("[thrust_curve]\nmax_thrust_n = 1.0\noutput_min = 2000.0\noutput_max = 1000.0\n", "thrust_curve.output_max"),
        ("[thrust_curve]\nmax_thrust_n = 1.0\nkv = 3\n", "thrust_curve.kv"),
    ],
)
def test_bad_thrust_curves_name_the_field(tmp_path, table, key):
    bad = tmp_path / "bad.toml"
    bad.write_text(DEFAULT_VEHICLE_PATH.read_text().split("[provenance]")[0] + table)
    result = runner.invoke(app, ["vehicle", "show", str(bad)])
    assert result.exit_code == 2 and f"field '{key}'" in result.output, result.output
    assert len(result.output.strip().splitlines()) == 1
