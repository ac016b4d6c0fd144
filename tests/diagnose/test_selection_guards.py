"""Selection that cannot hurt: held-out vetoes, strict interiors, one explanation for alike candidates,
noise floors from quiet segments, motor lag and latency against the setpoints, and --vehicle-name."""

import json

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from ndp_cli import tables as T
from ndp_cli.cli import app
from ndp_cli.diagnose import gap
from ndp_cli.diagnose.command import UNTESTABLE, command_response
from ndp_cli.diagnose.data import load_flight_data
from ndp_cli.diagnose.select import FitSet, SelectOptions, _at_bound, assign_folds, forward_select, score_candidate
from ndp_cli.diagnose.stage import DiagnoseOptions, diagnose
from ndp_cli.model.effects import EFFECTS, first_order_lag

runner = CliRunner()
SHORT = {"duration_s": 24.0, "gap_s": (11.0, 11.3)}


def _fitset(flight_folder, vehicle, case="null", seed=1, targets=None, flight=SHORT):
    folder, _ = flight_folder(case, seed, **flight)
    data = load_flight_data(folder, vehicle, vehicle_name="a")
    inputs = [p.inputs for p in data.pieces]
    resid = [gap.residual(x) for x in inputs] if targets is None else targets(inputs)
    folds, offset = [], 0
    for x in inputs:
        f, offset = assign_folds(x.t_s, 1.0, 5, offset)
        folds.append(f)
    weight = np.array([1 / 0.05] * 3 + [1 / 0.002] * 3)
    return FitSet.build(inputs, resid, folds, weight, 5), folds


def _drag(inputs, d):
    f, _ = EFFECTS["rotor_drag"]({"d_xy_nspm": d, "d_z_nspm": d}).wrench(inputs)
    return gap.smooth(inputs.t_s, np.concatenate([f, np.zeros_like(f)], axis=-1))


def test_a_candidate_worse_on_the_held_out_fifth_is_rejected(flight_folder, vehicle):
    """Drag in the training folds and the opposite in the held-out fifth: cross-validation passes, the veto holds."""

    def targets(inputs):
        out = []
        offset = 0
        for x in inputs:
            f, offset = assign_folds(x.t_s, 1.0, 5, offset)
            sign = np.where(f == 0, -1.0, 1.0)[:, None]
            out.append(sign * _drag(x, 0.4) + np.random.default_rng(0).normal(0, 0.05, (x.n, 6)) * [1, 1, 1, 0, 0, 0])
        return out

    fs, _ = _fitset(flight_folder, vehicle, targets=targets)
    score = score_candidate(fs, [], EFFECTS["rotor_drag"](), SelectOptions())
    assert score.gain > 0.5 and score.fold_wins == 4  # cross-validation alone would name it
    assert not score.accepted and score.test_gain < 0
    assert "worse on the held-out fifth" in score.reason
    chosen, rounds, _ = forward_select(fs, [EFFECTS["rotor_drag"]()], SelectOptions())
    assert chosen == [] and rounds[0].chosen is None


def test_a_fit_at_a_bound_is_a_finding_not_a_discovery(flight_folder, vehicle):
    """A thrust deficit of 70 %: the thrust-coefficient error stops at its -50 % bound and is not named."""

    def targets(inputs):
        out = []
        for x in inputs:
            f, t = EFFECTS["thrust_coefficient_error"]([-0.7]).wrench(x)
            out.append(gap.smooth(x.t_s, np.concatenate([f, 0 * t], axis=-1)))
        return out

    fs, _ = _fitset(flight_folder, vehicle, targets=targets)
    score = score_candidate(fs, [], EFFECTS["thrust_coefficient_error"](), SelectOptions())
    assert score.values["relative_error"] == pytest.approx(-0.5)
    assert not score.accepted and score.at_bound and "bound" in score.reason and "candidate library" in score.reason


def test_noise_floor_comes_from_quiet_segments():
    rng = np.random.default_rng(4)
    t = np.arange(0, 60, 0.01)
    quiet = (t % 20) < 8  # hover 8 s of every 20
    r = rng.normal(0, 1, (len(t), 6)) * np.array([0.1, 0.1, 0.2, 0.001, 0.001, 0.002])
    r[~quiet] += 3.0 * np.sin(7.0 * t[~quiet])[:, None]  # a fast, large unexplained signal where it is not quiet
    floor, info = gap.noise_floor([t], [r], [quiet])
    np.testing.assert_allclose(floor, [0.1, 0.1, 0.2, 0.001, 0.001, 0.002], rtol=0.1)
    assert "quiet hover" in info["source"]
    floor2, info2 = gap.noise_floor([t], [r], [np.zeros(len(t), bool)])  # no hover: the quietest fifth
    assert "quietest fifth" in info2["source"]
    np.testing.assert_allclose(floor2, floor, rtol=0.15)


def _command_flight(tmp_path, vehicle, tau_s=0.0, delay_s=0.0, with_cmd=True):
    """A hovering vehicle whose rotors follow a stepping command through a lag and a delay."""
    rng = np.random.default_rng(2)
    t = np.arange(0, 40, 0.01)
    u = 0.33 + 0.05 * np.repeat(rng.uniform(-1, 1, len(t) // 25 + 1), 25)[: len(t)]
    thrust = first_order_lag(t, np.interp(t - delay_s, t, u), tau_s) if tau_s else np.interp(t - delay_s, t, u)
    thrust_n = 4 * (17.666 * thrust - 1.206)
    speed = np.sqrt(thrust_n / (4 * vehicle.k_t_n_per_krpm2))
    n = len(t)
    df = pd.DataFrame({"vehicle": "a", "segment": "s", "t_s": t, "px_m": 0.0, "py_m": 0.0, "pz_m": 1.0,
                       "vx_mps": 0.0, "vy_mps": 0.0, "vz_mps": 0.0, "qw": 1.0, "qx": 0.0, "qy": 0.0, "qz": 0.0,
                       "wx_radps": 0.0, "wy_radps": 0.0, "wz_radps": 0.0})
    for c in T.ROTOR_SPEED:
        df[c] = speed + rng.normal(0, 0.01, n)
    if with_cmd:
        df[T.SETPOINT[0]] = u
    df.to_parquet(tmp_path / "f.parquet")
    return tmp_path / "f.parquet"


@pytest.mark.parametrize(("tau_s", "delay_s", "name", "value"), [(0.12, 0.0, "motor_lag", 0.12),
                                                               (0.05, 0.06, "latency", 0.06)])
def test_motor_lag_and_latency_against_the_setpoints(tmp_path, vehicle, tau_s, delay_s, name, value):
    declared = vehicle.replace(motor_time_constant_s=0.05)
    data = load_flight_data(_command_flight(tmp_path, vehicle, tau_s, delay_s), declared)
    folds = [assign_folds(p.inputs.t_s, 1.0, 5, 0)[0] for p in data.pieces]
    out = command_response(data, declared, folds, 5)
    best = out["candidates"][0]
    assert best["name"] == name and best["passes"]
    assert best["value"] == pytest.approx(value, rel=0.1)
    # the declared time constant alone is no discovery
    data0 = load_flight_data(_command_flight(tmp_path, vehicle, 0.05, 0.0), declared)
    folds0 = [assign_folds(p.inputs.t_s, 1.0, 5, 0)[0] for p in data0.pieces]
    out0 = command_response(data0, declared, folds0, 5)
    assert not any(c["passes"] for c in out0["candidates"])


def test_without_setpoints_lag_and_latency_are_untestable(tmp_path, vehicle):
    data = load_flight_data(_command_flight(tmp_path, vehicle, 0.1, with_cmd=False), vehicle)
    assert command_response(data, vehicle, [np.zeros(1)], 5) == {
        "available": False, "reason": UNTESTABLE, "declared_time_constant_s": None, "candidates": []}
    res = diagnose(tmp_path / "f.parquet", None, tmp_path / "out", options=DiagnoseOptions(figures=False))
    assert res.untestable["motor_lag"] == UNTESTABLE and res.untestable["latency"] == UNTESTABLE


def test_vehicle_name_diagnoses_one_vehicle_with_the_others_as_neighbours(tmp_path, flight_folder):
    folder, truth = flight_folder("downwash", 0, **SHORT)
    res = diagnose(folder, None, tmp_path / "a", options=DiagnoseOptions(figures=False, vehicle_name="a"))
    assert res.summary["diagnosed_vehicles"] == ["a"] and set(res.summary["vehicles"]) == {"a", "b"}
    assert {p["vehicle"] for p in res.summary["pieces"]} == {"a"}
    assert res.named and res.named[0].name == "downwash"
    out = runner.invoke(app, ["diagnose", str(folder), "--out", str(tmp_path / "x"), "--vehicle-name", "c"])
    assert out.exit_code == 2 and "field 'vehicle'" in out.output and len(out.output.strip().splitlines()) == 1


def test_a_wrong_rotor_order_is_reported_as_a_rotor_check(tmp_path, flight_folder, vehicle):
    """The spins reversed in the vehicle file: the model's yaw torque fights the measured one."""
    folder, _ = flight_folder("null", 1, **SHORT)
    wrong = vehicle.replace(rotor_spin=tuple(-s for s in vehicle.rotor_spin))
    wrong.save(tmp_path / "wrong.toml")
    res = diagnose(folder, tmp_path / "wrong.toml", tmp_path / "out", options=DiagnoseOptions(figures=False))
    tc = res.summary["torque_check"]
    assert tc["alarm"] and "check the rotor order or spins" in tc["message"]
    assert tc["measured_variance_explained"][2] < 0
    assert res.named == ()  # the torque mismatch does not turn into a force discovery
    right = diagnose(folder, None, tmp_path / "ok", options=DiagnoseOptions(figures=False))
    assert not right.summary["torque_check"]["alarm"]
    assert "check the rotor order" in (tmp_path / "out" / "report.md").read_text()
    assert json.loads((tmp_path / "out" / "diagnosis.json").read_text())["torque_check"]["alarm"]


def test_a_point_source_jet_is_the_kernels_limit_not_a_bound(flight_folder, vehicle):
    """A neighbour's wake from a point source (core 1 mm, below the kernel's 1 cm floor): the kernel fits with
    its core at the low bound, which stands for that limit, and is accepted; a strength beyond its range is not."""

    def wake(theta):
        def targets(inputs):
            rng = np.random.default_rng(3)
            out = []
            for x in inputs:
                f, _ = EFFECTS["downwash"](theta).wrench(x)
                noise = rng.normal(0, 0.002, (x.n, 3))
                out.append(gap.smooth(x.t_s, np.concatenate([f + noise, np.zeros_like(f)], axis=-1)))
            return out
        return targets

    fs, _ = _fitset(flight_folder, vehicle, case="downwash", targets=wake({"force_fraction": 0.3, "width_m": 0.3,
                                                                          "core_m": 0.001}))
    score = score_candidate(fs, [], EFFECTS["downwash"](), SelectOptions())
    assert score.values["core_m"] < 0.05  # far below every separation flown: the point source's far field
    assert score.values["force_fraction"] == pytest.approx(0.3, rel=0.05)
    assert score.at_bound == () and score.accepted, score.reason
    low = EFFECTS["downwash"]().parameter("core_m").low
    assert _at_bound(EFFECTS["downwash"]({"core_m": low}), 1e-3) == []
    assert _at_bound(EFFECTS["downwash"]({"core_m": low, "force_fraction": 1.0}), 1e-3) == [
        "force_fraction = 1 1 at its bound [0, 1]"]
    fs, _ = _fitset(flight_folder, vehicle, case="downwash", targets=wake({"force_fraction": 1.6, "width_m": 0.3,
                                                                          "core_m": 0.3}))
    score = score_candidate(fs, [], EFFECTS["downwash"](), SelectOptions())
    assert not score.accepted and any("force_fraction" in b for b in score.at_bound)


def test_an_own_vehicle_effect_is_not_named_for_a_residual_that_lives_under_a_neighbour(flight_folder, vehicle):
    """A neighbour's wake alone (the kernel's pull, with noise) and only the vehicle's own effects to choose from,
    with the locator's regime and the held-out fifth's veto out of it: a mass error fits part of the pull, but
    refitted where no neighbour is overhead it explains nothing there, so it is refused. A bias that holds
    everywhere (2 N along z; a mass error looks the same) is named, with what it explains apart from the
    neighbour."""
    from ndp_cli.diagnose.locate import LocateOptions

    def targets(inputs, bias_n=0.0):
        rng = np.random.default_rng(3)
        out = []
        for x in inputs:
            f, _ = EFFECTS["downwash"]({"force_fraction": 0.3, "width_m": 0.3, "core_m": 0.3}).wrench(x)
            f = f + rng.normal(0, 0.002, (x.n, 3)) + [0.0, 0.0, bias_n]
            out.append(gap.smooth(x.t_s, np.concatenate([f, np.zeros_like(f)], axis=-1)))
        return out

    own = ["mass_error", "force_bias", "thrust_coefficient_error"]
    unconfined = LocateOptions(max_sample_share=0.0)  # the locator names no regime
    no_veto = SelectOptions(min_test_support=10**9)  # nor does the held-out fifth judge: the guard alone decides
    fs, _ = _fitset(flight_folder, vehicle, case="downwash", targets=targets, flight={})
    grid = [{k: v[fs.index[i]] for k, v in gap.regimes(x).items()} for i, x in enumerate(fs.inputs)]
    assert sum(int(g["under_vehicle"].sum()) for g in grid) > 100  # the flight passes under its neighbour
    chosen, rounds, _ = forward_select(fs, [EFFECTS[n]() for n in own], no_veto, grid, unconfined)
    assert chosen == []
    mass = next(s for s in rounds[0].scores if s.name == "mass_error")
    assert mass.gain > 0.1 and mass.delta_bic < 0  # it explains part of the pull ...
    assert mass.apart_gain < 0.05 and "apart from every neighbour" in mass.reason  # ... and nothing apart from it
    fs, _ = _fitset(flight_folder, vehicle, case="downwash", targets=lambda x: targets(x, bias_n=2.0), flight={})
    chosen, rounds, _ = forward_select(fs, [EFFECTS[n]() for n in own], no_veto, grid, unconfined)
    assert chosen and chosen[0].name in own and rounds[0].scores[0].apart_gain > 0.5  # a bias, a mass: alike
