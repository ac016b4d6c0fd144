"""`ndp sysid loadcell --rotors`: the driven pair's spin from the vehicle file's rotor layout."""

import re
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from ndp_cli.cli import app
from ndp_cli.sysid.recordings import simulate_loadcell, write_recording_csv

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "model"))
from test_vehicle import vehicle_text  # noqa: E402

runner = CliRunner()


def test_pair_spin_comes_from_the_declared_layout(tmp_path, vehicle):
    vfile = tmp_path / "flfr.toml"
    vfile.write_text(vehicle_text())  # ESC 1 FL cw, 2 FR ccw, 3 RR cw, 4 RL ccw
    csv = write_recording_csv(simulate_loadcell(vehicle, seed=3, pair_spin=-1), tmp_path / "cw_pair.csv")
    png = ["--out-png", str(tmp_path / "x.png")]
    ok = runner.invoke(app, ["sysid", "loadcell", str(csv), "--rotors", "1,3", "--update", str(vfile), *png])
    assert ok.exit_code == 0, ok.output
    k_q = float(re.search(r"k_q \(N m/kRPM\^2\)\s+(\S+)", ok.output).group(1))
    assert k_q == pytest.approx(vehicle.k_q_nm_per_krpm2, rel=0.01)
    mixed = runner.invoke(app, ["sysid", "loadcell", str(csv), "--rotors", "1,2", "--update", str(vfile), *png])
    assert mixed.exit_code == 2 and "do not share a spin" in mixed.output
    assert len(mixed.output.strip().splitlines()) == 1
    no_vehicle = runner.invoke(app, ["sysid", "loadcell", str(csv), "--rotors", "1,3", *png])
    assert no_vehicle.exit_code == 2 and "--update FILE" in no_vehicle.output
