"""ndp label --model FILE: the labels are the residual beyond the augmented model (the downwash stays in them)."""

import json

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from ndp_cli import tables
from ndp_cli.cli import app
from ndp_cli.control.flatness import flat_to_state
from ndp_cli.control.model_effects import ModelEffects
from ndp_cli.control.trajectory import FigureEight
from ndp_cli.labels.label import LabelOptions, label
from ndp_cli.model.effects import EFFECTS, effects_table

DRAG = {"d_xy_nspm": 0.4, "d_z_nspm": 0.15}
KT = {"relative_error": -0.04}
OPTS = LabelOptions(zero_phase=True, tau_s=0.0, plots=False)  # central differences: no filter in the way


def _aug(vehicle, tmp_path, name="aug.toml", **effects):
    return vehicle.replace(effects=effects_table([EFFECTS[n](v) for n, v in effects.items()])).save(tmp_path / name)


@pytest.fixture(scope="module")
def drag_flight(tmp_path_factory, vehicle):
    """One vehicle on a fast figure eight whose true world is the nominal model + rotor drag + a 4 % thrust
    deficit (attitude and thrust from flatness through those forces); rotor speeds split the thrust equally."""
    tmp = tmp_path_factory.mktemp("drag_flight")
    true = ModelEffects(vehicle, (EFFECTS["rotor_drag"](DRAG), EFFECTS["thrust_coefficient_error"](KT)))
    traj = FigureEight(half_width_m=1.5, height_m=1.5, mean_speed_mps=1.8)
    t = np.arange(0.0, 24.0, 0.01)
    flat = traj.flat_outputs(t)
    state = flat_to_state(flat, vehicle)
    for _ in range(30):  # the attitude and thrust that fly the path through the forces
        force = true.state_force_W(state.state, state.input[:, 0])
        state = flat_to_state(flat, vehicle, force)
    f_c = state.input[:, 0]
    table = pd.DataFrame({"vehicle": "uav0", "segment": 0, "t_s": t})
    for cols, values in ((tables.POSITION, state.state[:, 0:3]), (tables.VELOCITY, state.state[:, 3:6]),
                         (tables.QUATERNION, state.state[:, 6:10]), (tables.BODY_RATE, state.input[:, 1:4])):
        for i, c in enumerate(cols):
            table[c] = values[:, i]
    speed = np.sqrt(f_c / (4.0 * vehicle.k_t_n_per_krpm2))
    for c in tables.ROTOR_SPEED:
        table[c] = speed
    (tmp / "flight").mkdir()
    table.to_parquet(tmp / "flight" / "flight.parquet", index=False)
    truth = true.state_force_W(state.state, f_c)
    return tmp, t, truth


def _forces(result):
    f = result.forces.sort_values("t_s")
    return f["t_s"].to_numpy(), f[list(tables.DISTURBANCE_FORCE)].to_numpy()


def _drag_at(vehicle, flight_dir, t, ts):
    table = pd.read_parquet(flight_dir / "flight.parquet")
    x = table[list(tables.POSITION + tables.VELOCITY + tables.QUATERNION)].to_numpy()[np.searchsorted(t, ts - 1e-9)]
    return ModelEffects(vehicle, (EFFECTS["rotor_drag"](DRAG),)).state_force_W(x, 0.0)


def test_labels_beyond_the_augmented_model_are_the_rest(drag_flight, tmp_path, vehicle):
    """Known answer: labels = true forces - the model's effects - the hover bias (a constant), to the central
    difference's error (the first and last samples, one-sided, left out)."""
    tmp, t, truth = drag_flight
    inner = slice(2, -2)
    plain = label(tmp / "flight", tmp_path / "plain", None, OPTS)
    ts, f_plain = _forces(plain)
    want = truth[np.searchsorted(t, ts - 1e-9)]
    bias = np.asarray(plain.manifest["bias"]["uav0"]["bias_n"])
    np.testing.assert_allclose(f_plain[inner], (want - bias)[inner], atol=2e-3)
    assert np.sqrt(np.mean(f_plain[:, 0] ** 2)) > 0.3  # without a model the labels hold the drag
    # beyond the exact model nothing is left
    aug = _aug(vehicle, tmp_path, rotor_drag=DRAG, thrust_coefficient_error=KT)
    beyond = label(tmp / "flight", tmp_path / "beyond", None, OPTS, model_file=aug)
    ts_b, f_beyond = _forces(beyond)
    assert np.array_equal(ts_b, ts)
    assert np.abs(f_beyond[inner]).max() < 2e-3
    m = beyond.manifest["model"]
    assert m["subtracted"] == {"rotor_drag": DRAG, "thrust_coefficient_error": KT} and m["left_in_labels"] == []
    assert m["path"] == str(aug) and len(m["sha256"]) == 64 and str(aug) in json.dumps(beyond.manifest["inputs"])
    # beyond the drag alone the thrust deficit is left
    drag_only = label(tmp / "flight", tmp_path / "drag_only", None, OPTS,
                      model_file=_aug(vehicle, tmp_path, "drag.toml", rotor_drag=DRAG))
    ts_d, f_d = _forces(drag_only)
    bias_d = np.asarray(drag_only.manifest["bias"]["uav0"]["bias_n"])
    rest = want - _drag_at(vehicle, tmp / "flight", t, ts_d) - bias_d
    np.testing.assert_allclose(f_d[inner], rest[inner], atol=2e-3)
    assert np.sqrt(np.mean(rest[:, 2] ** 2)) > 0.1  # the deficit is there to be seen


def test_the_downwash_stays_in_the_labels(drag_flight, tmp_path, vehicle):
    tmp, _, _ = drag_flight
    plain = label(tmp / "flight", tmp_path / "plain", None, OPTS)
    dw = {p.name: p.initial for p in EFFECTS["downwash"].parameters}
    kept = label(tmp / "flight", tmp_path / "kept", None, OPTS, model_file=_aug(vehicle, tmp_path, downwash=dw))
    np.testing.assert_array_equal(_forces(kept)[1], _forces(plain)[1])
    assert kept.manifest["model"]["subtracted"] == {} and kept.manifest["model"]["left_in_labels"] == ["downwash"]
    r = CliRunner().invoke(app, ["label", str(tmp / "flight"), "--out", str(tmp_path / "cli"), "--no-plots",
                                 "--model", str(_aug(vehicle, tmp_path, "both.toml", rotor_drag=DRAG, downwash=dw))])
    assert r.exit_code == 0, r.output
    assert "subtracted rotor_drag" in r.output and "left in the labels: downwash" in r.output
    help_text = CliRunner().invoke(app, ["label", "--help"]).output
    assert "downwash" in help_text and "--model" in help_text


@pytest.mark.parametrize(
    ("effects", "field"),
    [
        ({"rotor_drag": {"d_xy_nspm": 5.0, "d_z_nspm": 0.1}}, "effects.rotor_drag.d_xy_nspm"),
        ({"wind_shear": {"k": 1.0}}, "effects.wind_shear"),
        ({"mass_error": {"mass_error_kg": 3.0}}, "effects.mass_error.mass_error_kg"),
        ({"battery_sag": {"thrust_per_volt_1pv": 0.01, "reference_voltage_v": 15.2}},
         "effects.battery_sag.thrust_per_volt_1pv"),  # the table has no vbat_v
    ],
)
def test_bad_model_files_are_exit_2_naming_the_effect(drag_flight, tmp_path, vehicle, effects, field):
    tmp, _, _ = drag_flight
    bad = vehicle.replace(effects=effects).save(tmp_path / "bad.toml")
    out = tmp_path / "labels"
    r = CliRunner().invoke(app, ["label", str(tmp / "flight"), "--out", str(out), "--model", str(bad)])
    assert r.exit_code == 2, r.output
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("ERROR:") and f"field '{field}'" in lines[0], r.output
    assert not out.exists()


def test_a_model_of_another_vehicle_is_refused(drag_flight, tmp_path, vehicle):
    tmp, _, _ = drag_flight
    other = vehicle.replace(mass_kg=vehicle.mass_kg * 1.1,
                            effects=effects_table([EFFECTS["rotor_drag"](DRAG)])).save(tmp_path / "other.toml")
    base = vehicle.save(tmp_path / "vehicle.toml")
    r = CliRunner().invoke(app, ["label", str(tmp / "flight"), "--out", str(tmp_path / "x"), "--vehicle", str(base),
                                 "--model", str(other)])
    assert r.exit_code == 2 and "field 'mass_kg'" in r.output, r.output
