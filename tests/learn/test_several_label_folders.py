"""`ndp train` on several label folders (`--labels`) or a folder of them: their rows together."""

import json

import pytest
from typer.testing import CliRunner

from ndp_cli.cli import app
from ndp_cli.learn.dataset import load_labels
from ndp_cli.learn.synthetic import SyntheticOptions, write_synthetic_labels

runner = CliRunner()


@pytest.fixture()
def folders(tmp_path):
    return [write_synthetic_labels(tmp_path / "all" / f"flight{k}", SyntheticOptions(n_passes=6, seed=k))
            for k in range(2)]


def test_label_folders_read_together(folders, tmp_path):
    one, both = load_labels(folders[0]), load_labels(folders)
    assert both.n_train == one.n_train + load_labels(folders[1]).n_train
    assert load_labels(tmp_path / "all").paths == both.paths  # a folder of label folders
    assert both.sha256 != one.sha256


@pytest.mark.slow
def test_train_cli_takes_several_label_folders(folders, tmp_path):
    res = runner.invoke(app, ["train", str(folders[0]), "--labels", str(folders[1]), "--gamma", "0", "--epochs", "1",
                              "--hidden", "8", "--workers", "1", "--out", str(tmp_path / "model")])
    assert res.exit_code == 0, res.output
    metrics = json.loads((tmp_path / "model" / "metrics.json").read_text())
    both = load_labels(folders)
    assert metrics["labels"]["n_train"] == both.n_train and metrics["labels"]["sha256"] == both.sha256
