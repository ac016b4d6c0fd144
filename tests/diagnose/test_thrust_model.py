"""ndp diagnose reads rotor thrusts as the labels model them where the log carries motor commands: a motor at
its floor makes no thrust, and the thrusts pass the lag the labels fit (ndp_cli.labels.label.thrust_model)."""

import numpy as np
import pytest

from benchmarks.scripted.flights import GeneratorOptions, generate_flight
from ndp_cli import tables as T
from ndp_cli.diagnose.data import load_flight_data
from ndp_cli.labels.forces import lagged
from ndp_cli.labels.label import thrust_model

LAG_S = 0.05  # the motors' lag behind their commands in the known case
FLOOR_ROWS = slice(600, 700)  # vehicle a's rotor 1 commanded to its floor here (the map still reads a thrust)


def _commanded_table(vehicle, tmp_path, with_commands=True):
    """A two-vehicle flight whose rotor thrusts are logged as commands that lead the motion by LAG_S."""
    table = generate_flight("null", 0, vehicle, GeneratorOptions(duration_s=24.0, gap_s=(11.0, 11.3))).table
    made = vehicle.rotor_thrusts_n(table[list(T.ROTOR_SPEED)].to_numpy(float))
    logged = made.copy()
    for _, rows in table.groupby("vehicle"):  # the command whose first-order lag is the thrust made
        k = table.index.get_indexer(rows.index)
        alpha = np.exp(-float(np.median(np.diff(rows["t_s"].to_numpy()))) / LAG_S)
        logged[k[1:]] = (made[k[1:]] - alpha * made[k[:-1]]) / (1.0 - alpha)
    table = table.drop(columns=list(T.ROTOR_SPEED)).assign(**{c: logged[:, i] for i, c in enumerate(T.ROTOR_THRUST)})
    if with_commands:
        cmd = np.clip(logged / (2.0 * logged.max()), 0.01, 1.0)
        a = np.flatnonzero((table["vehicle"] == "a").to_numpy())[FLOOR_ROWS]
        cmd[a, 0] = 0.0
        table = table.assign(**{c: cmd[:, i] for i, c in enumerate(T.ROTOR_COMMAND)})
    path = tmp_path / "flight.parquet"
    table.to_parquet(path)
    return table, made, path


def test_the_labels_lag_and_floor_reach_the_diagnosis(tmp_path, vehicle):
    table, made, path = _commanded_table(vehicle, tmp_path)
    a = (table["vehicle"] == "a").to_numpy()
    rows, made_a = table[a], made[a]
    model = thrust_model(rows, "a", vehicle, path)
    assert model.thrust_lag_s == pytest.approx(LAG_S, abs=0.011)  # the labels find the known lag
    assert model.floor_samples == FLOOR_ROWS.stop - FLOOR_ROWS.start
    data = load_flight_data(path, vehicle, vehicle_name="a")
    assert data.thrust_model["a"]["thrust_lag_s"] == model.thrust_lag_s
    floor_t = rows["t_s"].to_numpy()[FLOOR_ROWS]
    stopped = settled_n = 0
    for p in data.pieces:
        t = p.inputs.t_s
        thrust = vehicle.rotor_thrusts_n(p.inputs.rotor_speed_krpm)
        k = np.searchsorted(model.t_s, t)
        assert np.allclose(thrust, lagged(t, model.thrusts_n[k], model.thrust_lag_s), rtol=1e-9, atol=1e-12)
        at_floor = np.isin(t, floor_t)
        stopped += int(at_floor.sum())
        assert np.all(model.thrusts_n[k][at_floor, 0] == 0.0)  # the motor at its floor makes none
        # a few lags past the piece's start, the lagged commands give back the thrust the motors made
        settled = (t - t[0] > 10 * LAG_S) & ~at_floor
        settled_n += int(settled.sum())
        err = thrust[settled, 1:].sum(axis=1) - made_a[k[settled], 1:].sum(axis=1)
        assert np.median(np.abs(err)) < 0.01 * vehicle.weight_n
    assert stopped > 0 and settled_n > 0


def test_without_motor_commands_the_thrusts_are_read_as_logged(tmp_path, vehicle):
    table, _, path = _commanded_table(vehicle, tmp_path, with_commands=False)
    data = load_flight_data(path, vehicle, vehicle_name="a")
    assert data.thrust_model == {}
    rows = table[table["vehicle"] == "a"].set_index("t_s")
    for p in data.pieces:
        logged = rows.loc[p.inputs.t_s, list(T.ROTOR_THRUST)].to_numpy(float)
        assert np.allclose(vehicle.rotor_thrusts_n(p.inputs.rotor_speed_krpm), np.clip(logged, 0, None))
