"""``ndp train`` writes one whole run: metrics.json lists exactly the bundles beside it."""

import json

import pytest

from ndp_cli.errors import NdpError
from ndp_cli.learn import sweep
from ndp_cli.learn.schedules import FAST
from ndp_cli.learn.sweep import TrainOptions, run_sweep


def _opts(*gammas):
    return TrainOptions(gammas=gammas, schedule=FAST.with_epochs(2), hidden=(16, 16), workers=1)


def _tree(folder):
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _failing(monkeypatch, bad):
    real = sweep.train_gamma
    calls = []

    def train_gamma(data, gamma, options, out, threads=None):
        calls.append(gamma)
        if gamma in bad:
            raise RuntimeError(f"simulated failure of γ = {gamma:g}")
        return real(data, gamma, options, out, threads)

    monkeypatch.setattr(sweep, "train_gamma", train_gamma)
    return calls


@pytest.fixture()
def earlier_run(small_labels, tmp_path):
    out = tmp_path / "models"
    run_sweep(small_labels, out, _opts(0.0, 2.0))
    return out


def test_a_failed_run_leaves_the_earlier_one_byte_for_byte(small_labels, earlier_run, monkeypatch):
    """It rewrote metrics.json with results [] next to the old bundles."""
    before = _tree(earlier_run)
    _failing(monkeypatch, {4.0, 8.0})
    with pytest.raises(NdpError, match="every γ failed"):
        run_sweep(small_labels, earlier_run, _opts(4.0, 8.0))
    assert _tree(earlier_run) == before
    assert sorted(p.name for p in earlier_run.parent.iterdir()) == ["models"]  # no staging left


def test_a_partly_failed_run_does_not_replace_a_complete_one(small_labels, earlier_run, monkeypatch):
    before = _tree(earlier_run)
    _failing(monkeypatch, {8.0})
    with pytest.raises(NdpError, match="complete earlier run .* is kept"):
        run_sweep(small_labels, earlier_run, _opts(2.0, 8.0))
    assert _tree(earlier_run) == before


def test_a_new_run_keeps_no_stale_bundles_and_reuses_finished_ones(small_labels, earlier_run, monkeypatch):
    """A successful run left gamma_* folders that its metrics.json did not list."""
    (earlier_run.parent / "keep.txt").write_text("beside, not inside")
    old_record = json.loads((earlier_run / "gamma_2" / "task.json").read_text())
    calls = _failing(monkeypatch, set())
    result = run_sweep(small_labels, earlier_run, _opts(2.0, 4.0))
    assert calls == [4.0]  # γ = 2 with the same labels and options is carried over, not retrained
    assert json.loads((earlier_run / "gamma_2" / "task.json").read_text()) == old_record
    bundles = sorted(p.name for p in earlier_run.glob("gamma_*"))
    metrics = json.loads((earlier_run / "metrics.json").read_text())
    assert bundles == ["gamma_2", "gamma_4"] == sorted(r["bundle"] for r in metrics["results"])
    assert metrics["complete"] is True and [r["gamma"] for r in result.rows] == [2.0, 4.0]
    manifest = json.loads((earlier_run / "manifest.json").read_text())
    assert manifest["stage"] == "train" and manifest["bundles"] == ["gamma_2", "gamma_4"]
    assert (earlier_run.parent / "keep.txt").read_text() == "beside, not inside"


def test_files_a_user_put_in_the_run_folder_stop_the_replacement(small_labels, earlier_run):
    (earlier_run / "notes.txt").write_text("mine")
    before = _tree(earlier_run)
    with pytest.raises(NdpError, match=r"holds files that ndp did not write \(notes.txt\)"):
        run_sweep(small_labels, earlier_run, _opts(2.0))
    assert _tree(earlier_run) == before
    run_sweep(small_labels, earlier_run, _opts(2.0), overwrite=True)
    assert not (earlier_run / "notes.txt").exists()


def test_the_output_may_not_hold_the_labels(small_labels):
    with pytest.raises(NdpError, match="would delete that input"):
        run_sweep(small_labels, small_labels.parent, _opts(2.0), overwrite=True)
    with pytest.raises(NdpError, match="would delete that input"):
        run_sweep(small_labels / "labels.parquet", small_labels, _opts(2.0), overwrite=True)
