"""The data card's commands run as written and print the figures its table states."""

import re
import shlex
from pathlib import Path

import pytest
from typer.testing import CliRunner

from ndp_cli.cli import app
from ndp_cli.model.vehicle import DEFAULT_VEHICLE_PATH, load_vehicle

ROOT = Path(__file__).resolve().parents[2]
CARD = (ROOT / "datasets" / "sysid" / "CARD.md").read_text()
runner = CliRunner()


def _card_table() -> dict[str, float]:
    rows = re.findall(r"^\| (k_t|k_q|motor time constant|I_xx|I_yy|I_zz) [^|]*\| [^|]*\| (\S+) ±", CARD, re.M)
    return {name: float(value) for name, value in rows}


def test_card_commands_identify_the_truth(tmp_path, monkeypatch, vehicle):
    monkeypatch.chdir(ROOT)  # the card's paths are relative to the repository
    commands = [shlex.split(line)[1:] for line in re.findall(r"^ndp sysid .*$", CARD, re.M)]
    assert [c[1] for c in commands] == ["loadcell", "bifilar", "bifilar", "bifilar"]
    target = tmp_path / "quad.toml"
    target.write_bytes(DEFAULT_VEHICLE_PATH.read_bytes())
    printed: dict[str, float] = {}
    for k, args in enumerate(commands):
        result = runner.invoke(app, [*args, "--update", str(target), "--out-png", str(tmp_path / f"{k}.png")])
        assert result.exit_code == 0, result.output
        for name, value in re.findall(
            r"^  (k_t|k_q|motor time constant|I_xx|I_yy|I_zz) \([^)]*\)\s+(\S+)", result.output, re.M
        ):
            printed[name] = float(value)
    table = _card_table()
    assert set(table) == set(printed) == {"k_t", "k_q", "motor time constant", "I_xx", "I_yy", "I_zz"}
    for name, value in table.items():
        assert printed[name] == pytest.approx(value, rel=1e-4), name
    updated = load_vehicle(target)
    assert updated.k_t_n_per_krpm2 == pytest.approx(vehicle.k_t_n_per_krpm2, rel=0.01)
    assert updated.k_q_nm_per_krpm2 == pytest.approx(vehicle.k_q_nm_per_krpm2, rel=0.01)
    assert updated.inertia_kgm2 == pytest.approx(vehicle.inertia_kgm2, rel=0.02)
    assert updated.mass_kg == vehicle.mass_kg and updated.rotor_spin == vehicle.rotor_spin
