"""Owned output folders and the crash-safe folder swap of ``ndp_cli.artifacts``."""

import json
import os
import signal
import subprocess
import sys

import pytest
from typer.testing import CliRunner

from ndp_cli import artifacts
from ndp_cli.artifacts import (
    aside_path,
    atomic_dir,
    atomic_path,
    check_output_dir,
    make_manifest,
    recover,
    write_json_atomic,
    written_by,
)
from ndp_cli.cli import app
from ndp_cli.errors import ArtifactError


def _tree(folder):
    """Every file under ``folder`` with its bytes (what 'unchanged byte for byte' compares)."""
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _ndp_folder(path, stage="ingest", text="old"):
    path.mkdir(parents=True)
    (path / "data.txt").write_text(text)
    write_json_atomic(path / "manifest.json", make_manifest(stage, 1))
    return path


@pytest.fixture(params=["exchange", "aside"])
def swap_mode(request, monkeypatch):
    """Both swaps: renameat2(RENAME_EXCHANGE), and the rename-aside fallback where it is missing."""
    used = []
    if request.param == "aside":
        monkeypatch.setattr(artifacts, "exchange_paths", lambda a, b: False)
    elif artifacts._libc_renameat2() is None:
        pytest.skip("no renameat2 in this libc")
    else:
        real = artifacts.exchange_paths
        monkeypatch.setattr(artifacts, "exchange_paths", lambda a, b: used.append(real(a, b)) or used[-1])
    return used


def test_folder_swap_replaces_and_leaves_nothing_beside(tmp_path, swap_mode):
    target = _ndp_folder(tmp_path / "out")
    with atomic_dir(target, stage="ingest") as staging:
        (staging / "data.txt").write_text("new")
        write_json_atomic(staging / "manifest.json", make_manifest("ingest", 1))
    assert (target / "data.txt").read_text() == "new"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]
    assert swap_mode in ([], [True])  # the exchange, where used, swapped in one step


def test_interrupt_between_the_renames_keeps_the_old_result(tmp_path, monkeypatch):
    """The old swap renamed the old folder into the staging folder, then deleted both on an interrupt."""
    monkeypatch.setattr(artifacts, "exchange_paths", lambda a, b: False)
    target = _ndp_folder(tmp_path / "out")
    real_replace = os.replace
    calls = []

    def interrupted_second_rename(src, dst):
        calls.append((src, dst))
        if len(calls) == 2:
            raise KeyboardInterrupt
        real_replace(src, dst)

    monkeypatch.setattr(os, "replace", interrupted_second_rename)
    with pytest.raises(KeyboardInterrupt), atomic_path(target) as staging:
        staging.mkdir()
        (staging / "data.txt").write_text("new")
    monkeypatch.setattr(os, "replace", real_replace)
    assert (target / "data.txt").read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


KILLED_MID_SWAP = """
import os, sys
from pathlib import Path
from ndp_cli import artifacts
artifacts.exchange_paths = lambda a, b: False
real = os.replace
n = [0]
def replace(src, dst):
    n[0] += 1
    real(src, dst)
    if n[0] == 1:
        os.kill(os.getpid(), 9)  # killed between the two renames
os.replace = replace
with artifacts.atomic_path(Path(sys.argv[1])) as staging:
    staging.mkdir()
    (staging / "data.txt").write_text("new")
"""


def test_a_process_killed_mid_swap_is_recovered_on_the_next_write(tmp_path):
    target = _ndp_folder(tmp_path / "out")
    proc = subprocess.run([sys.executable, "-c", KILLED_MID_SWAP, str(target)], capture_output=True)
    assert proc.returncode == -signal.SIGKILL
    assert not target.exists() and aside_path(target).is_dir()  # the window the fallback leaves
    assert check_output_dir(target, stage="ingest") == target  # recovered before it is judged
    assert (target / "data.txt").read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]  # the dead process's staging folder went too


def test_recover_drops_an_aside_copy_when_the_new_result_is_in(tmp_path):
    target = _ndp_folder(tmp_path / "out", text="new")
    _ndp_folder(aside_path(target), text="old")
    recover(target)
    assert (target / "data.txt").read_text() == "new" and not aside_path(target).exists()


def test_output_may_not_be_or_contain_an_input(tmp_path):
    (tmp_path / "logs").mkdir()
    log = tmp_path / "logs" / "a.bag"
    log.write_bytes(b"data")
    for out in (tmp_path / "logs", tmp_path, log):
        with pytest.raises(ArtifactError, match="would delete that input"):
            check_output_dir(out, [log], overwrite=True)
    # a symlinked alias of the folder is the same folder
    (tmp_path / "alias").symlink_to(tmp_path / "logs")
    with pytest.raises(ArtifactError, match="contains the input"):
        check_output_dir(tmp_path / "alias", [log], overwrite=True)
    assert check_output_dir(tmp_path / "logs" / "out", [log]) == tmp_path / "logs" / "out"  # inside is fine


def test_only_folders_ndp_wrote_for_the_stage_are_replaced(tmp_path):
    user = tmp_path / "user"
    user.mkdir()
    (user / "notes.txt").write_text("mine")
    with pytest.raises(ArtifactError, match="not written by ndp"):
        check_output_dir(user, stage="ingest")
    (tmp_path / "file").write_text("x")
    with pytest.raises(ArtifactError, match="not a folder"):
        check_output_dir(tmp_path / "file", stage="ingest")
    campaign = _ndp_folder(tmp_path / "campaign", stage="sitl-collect")
    with pytest.raises(ArtifactError, match="output of 'ndp sitl-collect', not of 'ndp ingest'"):
        check_output_dir(campaign, stage="ingest")
    assert written_by(campaign) == "sitl-collect" and written_by(user) is None
    (tmp_path / "empty").mkdir()
    for ok in (tmp_path / "empty", tmp_path / "new", _ndp_folder(tmp_path / "old")):
        check_output_dir(ok, stage="ingest")
    for forced in (user, tmp_path / "file", campaign):
        check_output_dir(forced, stage="ingest", overwrite=True)


def test_write_errors_name_the_target_not_the_staging_folder(tmp_path):
    (tmp_path / "ro").mkdir()
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(ArtifactError) as info, atomic_dir(blocker / "out"):
        pass
    assert str(info.value).startswith(str(blocker / "out")) and ".tmp" not in str(info.value)
    if os.geteuid() != 0:  # root writes anywhere
        (tmp_path / "ro").chmod(0o500)
        with pytest.raises(ArtifactError, match="Permission denied"), atomic_dir(tmp_path / "ro" / "out"):
            pass


def test_ingest_into_the_folder_of_its_input_deletes_nothing(tmp_path):
    """``ndp ingest DIR/a.bag --out DIR`` deleted the log, its siblings and the user's notes, exit 0."""
    from benchmarks.scripted.flights import SyntheticFlightOptions, simulate_flight
    from ndp_cli.logs.mavros_writer import write_mavros_log
    from ndp_cli.model.vehicle import load_vehicle

    data = tmp_path / "data"
    data.mkdir()
    flight = simulate_flight(load_vehicle(), SyntheticFlightOptions(duration_s=2.0, hover_s=1.0))
    log = write_mavros_log(data / "a.bag", flight.streams, "bag")
    (data / "truth.parquet").write_bytes(b"truth")
    (data / "notes.txt").write_text("mine")
    write_json_atomic(data / "manifest.json", make_manifest("sitl-collect", 1))
    before = _tree(data)
    runner = CliRunner()
    for extra in ([], ["--overwrite"]):
        res = runner.invoke(app, ["ingest", str(log), "--out", str(data), *extra])
        assert res.exit_code == 2, res.output
        assert res.output.count("ERROR:") == 1 and "would delete that input" in res.output
        assert _tree(data) == before
    res = runner.invoke(app, ["ingest", str(log), "--out", str(tmp_path / "flight")])
    assert res.exit_code == 0, res.output
    assert json.loads((tmp_path / "flight" / "manifest.json").read_text())["stage"] == "ingest"


def test_staging_of_a_dead_process_is_removed(tmp_path):
    """Staging folders carry the writer's pid: one of a dead process is removed, a live one's kept."""
    target = tmp_path / "out"
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    stale = tmp_path / f".out.ndp-{int(dead.stdout)}.abc.tmp"
    live = tmp_path / f".out.ndp-{os.getpid()}.abc.tmp"
    stale.mkdir()
    live.mkdir()
    recover(target)
    assert not stale.exists() and live.exists()


