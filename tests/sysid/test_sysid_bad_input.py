"""Every kind of bad input: one-line error naming the file and the problem, exit 2, vehicle file untouched."""

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from ndp_cli.cli import app
from ndp_cli.model.vehicle import DEFAULT_VEHICLE_PATH, load_vehicle
from ndp_cli.sysid.recordings import simulate_bifilar, simulate_loadcell

runner = CliRunner()
VEHICLE = load_vehicle()
BIFILAR_ARGS = ["--axis", "x", "--mass-kg", "1.5344", "--wire-separation-m", "0.25", "--wire-length-m", "1.0"]


def _swap_rows(frame: pd.DataFrame) -> pd.DataFrame:
    order = np.arange(len(frame))
    order[[300, 301]] = order[[301, 300]]
    return frame.iloc[order]


def _repeat_time(frame: pd.DataFrame) -> pd.DataFrame:
    frame = frame.copy()
    frame.loc[frame.index[401], "t_s"] = frame["t_s"].iloc[400]
    return frame


def _nan(column: str):
    def edit(frame: pd.DataFrame) -> pd.DataFrame:
        frame = frame.astype({column: float})
        frame.loc[frame.index[250], column] = np.nan
        return frame

    return edit


def _text(column: str):
    def edit(frame: pd.DataFrame) -> pd.DataFrame:
        frame = frame.astype({column: object})
        frame.loc[frame.index[20], column] = "n/a?"
        return frame

    return edit


def _ramp(frame: pd.DataFrame) -> pd.DataFrame:
    """Rotor speeds swept slowly up and down: no level is ever held."""
    t = frame["t_s"].to_numpy()
    rpm = np.rint(6000 + 7000 * (1 - np.cos(2 * np.pi * t / t[-1])))
    force = VEHICLE.k_t_n_per_krpm2 * 2 * (rpm / 1000) ** 2
    return frame.assign(
        rpm_a=rpm, rpm_b=rpm, force_n=force, torque_nm=-VEHICLE.k_q_nm_per_krpm2 / VEHICLE.k_t_n_per_krpm2 * force
    )


def _one_level(frame: pd.DataFrame) -> pd.DataFrame:
    """The rotors held at one speed: a plateau, but nothing to tell a slope from."""
    n = len(frame)
    rng = np.random.default_rng(0)
    rpm = np.rint(9000 + rng.normal(0, 20, n))
    return frame.assign(rpm_a=rpm, rpm_b=rpm, force_n=4.56 + rng.normal(0, 0.03, n))


LOADCELL_CASES = {
    "missing column": (lambda f: f.drop(columns="torque_nm"), [], ["torque_nm", "missing column"]),
    "unsorted time": (_swap_rows, [], ["t_s", "not sorted"]),
    "repeated time": (_repeat_time, [], ["t_s", "repeated time stamp"]),
    "NaN force": (_nan("force_n"), [], ["force_n", "NaN", "line 252"]),
    "text in a number column": (_text("rpm_b"), [], ["rpm_b", "expected a number", "line 22"]),
    "slow sweep, no plateaus": (_ramp, [], ["no distinguishable plateaus"]),
    "one level only": (_one_level, [], ["no distinguishable plateaus", "1 distinct"]),
    "torque sign of the other pair": (lambda f: f, ["--spin", "cw"], ["torque_nm", "sign of a ccw pair"]),
    "renamed column not given": (lambda f: f.rename(columns={"rpm_a": "esc1"}), [], ["rpm_a", "esc1"]),
}

BIFILAR_CASES = {
    "missing column": (lambda f: f.rename(columns={"rate_radps": "gyro_z"}), [], ["rate_radps", "missing column"]),
    "unsorted time": (_swap_rows, [], ["t_s", "not sorted"]),
    "repeated time": (_repeat_time, [], ["t_s", "repeated time stamp"]),
    "NaN rate": (_nan("rate_radps"), [], ["rate_radps", "NaN"]),
    "no oscillation": (lambda f: simulate_bifilar(VEHICLE, "x", seed=4, initial_angle_rad=0.0), [], ["no oscillation"]),
    "two periods recorded": (
        lambda f: simulate_bifilar(VEHICLE, "x", seed=4, duration_s=0.2 + 2.2 * 1.256, release_s=0.2),
        [],
        ["period(s) of oscillation", "at least 3"],
    ),
    "damped out after two periods": (
        lambda f: simulate_bifilar(VEHICLE, "x", seed=4, damping_ratio=0.4),
        [],
        ["period(s) of oscillation", "at least 3"],
    ),
    "wire length zero": (lambda f: f, ["--wire-length-m", "0"], ["wire_length_m", "positive"]),
    "negative mass": (lambda f: f, ["--mass-kg", "-1.5"], ["mass_kg", "positive"]),
}


def _run(tmp_path: Path, command: str, frame: pd.DataFrame, extra: list[str]):
    csv = tmp_path / "bad_recording.csv"
    frame.to_csv(csv, index=False)
    target = tmp_path / "quad.toml"
    target.write_bytes(DEFAULT_VEHICLE_PATH.read_bytes())
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    base = BIFILAR_ARGS if command == "bifilar" else []
    args = ["sysid", command, str(csv), *base, *extra, "--update", str(target), "--out-png", str(tmp_path / "f.png")]
    result = runner.invoke(app, args)
    after = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    return result, csv, before, after


def _check(result, csv: Path, before, after, needles: list[str]) -> None:
    assert result.exit_code == 2, result.output
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("ERROR: "), result.output
    assert str(csv) in lines[0]
    for needle in needles:
        assert needle in lines[0], lines[0]
    assert "Traceback" not in result.output
    assert after == before  # the vehicle file byte for byte, and nothing new written


@pytest.fixture(scope="module")
def loadcell_frame():
    return simulate_loadcell(VEHICLE, seed=21)


@pytest.fixture(scope="module")
def bifilar_frame():
    return simulate_bifilar(VEHICLE, "x", seed=21)


@pytest.mark.parametrize("case", list(LOADCELL_CASES))
def test_loadcell_bad_input(tmp_path, loadcell_frame, case):
    edit, extra, needles = LOADCELL_CASES[case]
    _check(*_run(tmp_path, "loadcell", edit(loadcell_frame), extra), needles)


@pytest.mark.parametrize("case", list(BIFILAR_CASES))
def test_bifilar_bad_input(tmp_path, bifilar_frame, case):
    edit, extra, needles = BIFILAR_CASES[case]
    _check(*_run(tmp_path, "bifilar", edit(bifilar_frame), extra), needles)


def test_missing_csv_and_missing_vehicle_file(tmp_path):
    absent = tmp_path / "absent.csv"
    result = runner.invoke(app, ["sysid", "loadcell", str(absent), "--out-png", str(tmp_path / "f.png")])
    assert result.exit_code == 2 and "absent.csv: no such file" in result.output
    csv = tmp_path / "ok.csv"
    simulate_loadcell(VEHICLE, seed=1).to_csv(csv, index=False)
    result = runner.invoke(app, ["sysid", "loadcell", str(csv), "--update", str(tmp_path / "nope.toml")])
    assert result.exit_code == 2 and "nope.toml" in result.output
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ok.csv"]  # no figure, no vehicle file


def test_empty_file(tmp_path):
    csv = tmp_path / "empty.csv"
    csv.write_text("")
    result = runner.invoke(app, ["sysid", "bifilar", str(csv), *BIFILAR_ARGS])
    assert result.exit_code == 2 and "empty.csv: empty file" in result.output
