"""The real Crazyflie development set end to end: ingest, labels and one leave-one-flight-out fold.

Figures measured with ``benchmarks/real_flights.py`` (6,000 steps, gamma 1) that these assertions stand on:
labels under the neighbour within 0-2 % of the PWM residual on the random walks and 12 % on the swap of
December 11; leave-one-flight-out skill (z) 0.78 on random walk 04 (0.80 on 05); motors at their top in
11-14 % of cf50's samples in that swap, the ceiling at 0.14 N; clocks of the three-vehicle swap -33 and
-24 ms from the vehicles' motion onsets. Runs when ``../shared/realdata/crazyflie_dev`` is present.
"""

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from ndp_cli import tables

DATA = Path(__file__).resolve().parents[3] / "shared" / "realdata" / "crazyflie_dev"
pytestmark = [
    pytest.mark.realdata,
    pytest.mark.skipif(not (DATA / "CARD.md").is_file(), reason=f"the real development set is not at {DATA}"),
]
UNDER = dict(radius_m=0.10, dz_m=(0.2, 0.7))  # as benchmarks/real_flights.py


def under(t: pd.DataFrame) -> np.ndarray:
    return ((np.hypot(t["dpx_m"], t["dpy_m"]) < UNDER["radius_m"]) & (t["dpz_m"] > UNDER["dz_m"][0])
            & (t["dpz_m"] < UNDER["dz_m"][1])).to_numpy()


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    """Every flight ingested (clocks on the motion onsets) and labelled as the benchmark does."""
    from ndp_cli.labels.label import LabelOptions, label
    from ndp_cli.logs.ingest import IngestOptions, ingest

    root = tmp_path_factory.mktemp("realdata")
    text = (DATA / "map.toml").read_text().replace("[time]", "[vehicle]\nfile_pattern = '^(cf\\d+)_'\n\n[time]", 1)
    text += "".join(f'rotor{i}_cmd = {{ column = "u{i}[PWM]" }}\n' for i in range(1, 5))
    (root / "map.toml").write_text(text)
    names = {}
    for folder in sorted((DATA / "flights").iterdir()):
        for run in sorted({p.stem.rsplit("_", 1)[1] for p in folder.glob("*.csv")}):
            name = f"{folder.name}_{run}"
            ingest(sorted(folder.glob(f"*_{run}.csv")), root / name / "flight", IngestOptions(
                csv_map=root / "map.toml", vehicle_file=DATA / "vehicle.toml", refine_clock=True,
                clock_cue="onsets"))
            label(root / name / "flight", root / name / "labels", DATA / "vehicle.toml", LabelOptions(
                zero_phase=True, thrust_lag_s="auto", bias="apart", plots=False))
            names[name] = root / name
    return names


def manifest(path: Path, stage: str) -> dict:
    return json.loads((path / stage / "manifest.json").read_text())


def test_motors_at_their_limits_are_found_and_counted(work):
    swap = manifest(work["19_12_11_2019_swap_small_small_02"], "labels")["bias"]["cf50"]
    lim = swap["motor_limits"]
    assert 0.10 <= lim["top_samples"] / lim["labelled_samples"] <= 0.16  # measured 0.12
    assert lim["floor_samples"] > 100  # a motor stopped by the attitude loop, modelled as no thrust
    ceiling = swap["flights"]["0"]["motor_limits"]["thrust_ceiling_n"]
    assert ceiling == pytest.approx(0.142, abs=0.005)  # the firmware's cap, about 14.5 gf per motor
    walk = manifest(work["20_12_20_2019_random_walk_sss_00"], "labels")["bias"]
    assert all(v["motor_limits"]["top_samples"] > 0.3 * v["motor_limits"]["labelled_samples"] for v in walk.values())


def test_clocks_are_refined_on_the_fleets_motion_onsets(work):
    stacked = manifest(work["20_12_20_2019_swap_sss_00"], "flight")["flights"][0]["clock_refinement"]
    for ns in ("cf51", "cf52"):
        assert stacked[ns]["applied"] and abs(stacked[ns]["lag_s"]) < 0.05  # -33 and -24 ms measured
    walk = manifest(work["19_12_11_2019_random_walk_small_small_04"], "flight")["flights"][0]["clock_refinement"]
    assert not walk["cf51"]["applied"]  # independent random walks start no moves together


def pwm_residual_z(flight: Path, labels: dict) -> dict[str, pd.Series]:
    """m a - sum thrust along world z, with the labels' modelled thrusts, lag and bias."""
    from ndp_cli.labels.forces import lagged
    from ndp_cli.labels.limits import modelled_thrusts_n, motor_limits
    from ndp_cli.model.frames import E_Z, quat_rotate
    from ndp_cli.model.vehicle import load_vehicle

    mass = load_vehicle(DATA / "vehicle.toml").mass_kg
    table = pd.read_parquet(flight / "flight.parquet")
    out = {}
    for ns, rows in table.groupby("vehicle"):
        info = labels["bias"][ns]["flights"]["0"]
        parts = []
        for _, seg in rows.groupby("segment"):
            if len(seg) < 3:
                continue
            thrust = seg[list(tables.ROTOR_THRUST)].to_numpy(float)
            thrust = lagged(seg["t_s"].to_numpy(), modelled_thrusts_n(thrust, motor_limits(seg, thrust)),
                            info["thrust_lag"]["thrust_lag_s"]).sum(axis=1)
            z = quat_rotate(seg[list(tables.QUATERNION)].to_numpy(float),
                            mass * seg[list(tables.SPECIFIC_FORCE)].to_numpy(float) - thrust[:, None] * E_Z)[:, 2]
            parts.append(pd.Series(z - info["bias_n"][2], index=seg["t_s"].to_numpy()))
        out[ns] = pd.concat(parts)
    return out


@pytest.mark.parametrize("name,pair", [("19_12_11_2019_random_walk_small_small_04", ("cf50", "cf51")),
                                       ("19_12_11_2019_random_walk_small_small_05", ("cf51", "cf50")),
                                       ("19_12_11_2019_swap_small_small_02", ("cf50", "cf51"))])
def test_labels_under_the_neighbour_agree_with_the_pwm_residual(work, name, pair):
    labels = pd.read_parquet(work[name] / "labels" / "labels.parquet")
    rows = labels[(labels["vehicle"] == pair[0]) & (labels["neighbor"] == pair[1])]
    rows = rows[under(rows)]
    resid = pwm_residual_z(work[name] / "flight", manifest(work[name], "labels"))[pair[0]]
    pwm = resid.reindex(rows["t_s"].to_numpy()).mean()
    assert len(rows) > 300 and rows["fdz_n"].mean() < -0.03  # 32-48 mN measured
    assert abs(rows["fdz_n"].mean() - pwm) <= 0.15 * abs(pwm)  # measured 1, 2 and 12 %


def test_three_vehicle_flights_give_complete_sum_labels(work):
    labels = pd.read_parquet(work["20_12_20_2019_swap_sss_00"] / "labels" / "labels.parquet")
    per_ego = labels.groupby(["vehicle", "t_s"]).size()
    assert (per_ego == 2).all()  # every labelled instant of a vehicle has both its neighbours
    assert labels.groupby(["vehicle", "t_s"])["fdz_n"].nunique().max() == 1  # one force, the sum over them


def test_one_flight_left_out_is_predicted_and_the_model_is_bounded_off_its_data(work, tmp_path):
    from ndp_cli.learn.dataset import gated_rows
    from ndp_cli.learn.schedules import FAST
    from ndp_cli.learn.sweep import TrainOptions, run_sweep
    from ndp_cli.model.bundle import load_bundle

    held = "19_12_11_2019_random_walk_small_small_04"
    train = [p / "labels" for n, p in work.items() if n != held]
    res = run_sweep(train, tmp_path / "lofo", TrainOptions(
        gammas=(1.0,), schedule=FAST.replace(min_steps=2500, max_steps=2500, keep="last"), workers=1, device="cpu",
        neighbours="sum", gate_height_m=0.1, weighting="uncertainty"), test_labels=[work[held] / "labels"])
    row = res.rows[0]
    assert row["out_of_support"]["passed"]
    bundle = load_bundle(tmp_path / "lofo" / row["bundle"])
    t = pd.read_parquet(work[held] / "labels" / "labels.parquet")
    x = t[list(tables.LABEL_FEATURES)].to_numpy(float)
    t = t.assign(pz=bundle.predict(x)[:, 2] * gated_rows(x, 0.1, None))
    ego = t.groupby(["vehicle", "t_s"]).agg(fz=("fdz_n", "first"), pz=("pz", "sum"))
    skill = 1.0 - np.mean((ego["fz"] - ego["pz"]) ** 2) / np.var(ego["fz"])
    assert skill >= 0.7  # 0.81 measured (the benchmark's 6,000 steps: 0.81); the target is 0.5
    for ego, share in (("cf50", 0.15), ("cf51", 0.2)):  # 9 % and 16 % measured (6,000 steps: 7 % and 14 %)
        u = t[under(t) & (t["vehicle"] == ego)]
        assert abs(u["pz"].mean() - u["fdz_n"].mean()) <= share * abs(u["fdz_n"].mean())
    # asked about neighbours far from every flight: nothing beyond the support, never more than the bound
    far = np.zeros((4, 6))
    far[:, 2] = [3.0, -2.0, 0.5, 0.5]
    far[2:, 0] = [2.0, -5.0]
    assert np.all(bundle.predict(far) == 0.0)
    bound = bundle.meta["envelope"]["max_force_n"]
    assert 0.05 < bound < 0.2  # 1.25 x the 99.9th percentile of the labels' |F| (0.105 N measured)
    rng = np.random.default_rng(0)
    probe = rng.uniform(-3.0, 3.0, size=(20000, 6))
    assert np.linalg.norm(bundle.predict(probe), axis=1).max() <= bound + 1e-12
