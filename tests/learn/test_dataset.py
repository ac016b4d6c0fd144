import numpy as np
import pytest

from ndp_cli.errors import InputDataError
from ndp_cli.learn.dataset import load_labels
from ndp_cli.learn.synthetic import SyntheticOptions, synthetic_labels


@pytest.fixture()
def table():
    return synthetic_labels(SyntheticOptions(n_passes=10))


def test_folder_and_file_read_the_same(small_labels):
    a = load_labels(small_labels)
    b = load_labels(small_labels / "labels.parquet")
    assert a.sha256 == b.sha256 and len(a.sha256) == 64
    assert np.array_equal(a.x_train, b.x_train) and a.x_train.shape[1] == 6 and a.y_test.shape[1] == 3
    assert a.n_train > 1000 and a.n_test > 200


def _write(table, tmp_path):
    path = tmp_path / "bad.parquet"
    table.to_parquet(path, index=False)
    return path


def _error(path):
    with pytest.raises(InputDataError) as exc:
        load_labels(path)
    msg = str(exc.value)
    assert "\n" not in msg and str(path) in msg
    return msg


def test_missing_column(table, tmp_path):
    msg = _error(_write(table.drop(columns=["dvy_mps"]), tmp_path))
    assert "field 'dvy_mps'" in msg and "missing" in msg


def test_extra_column(table, tmp_path):
    table["thrust_n"] = 1.0
    msg = _error(_write(table, tmp_path))
    assert "field 'thrust_n'" in msg and "unexpected" in msg


def test_nan(table, tmp_path):
    table.loc[17, "fdz_n"] = np.nan
    msg = _error(_write(table, tmp_path))
    assert "field 'fdz_n'" in msg and "row 17" in msg


def test_too_few_rows(table, tmp_path):
    msg = _error(_write(table.iloc[:60], tmp_path))
    assert "field 'split'" in msg and "need at least" in msg


def test_unknown_split(table, tmp_path):
    table.loc[3, "split"] = "validation"
    msg = _error(_write(table, tmp_path))
    assert "validation" in msg


def test_not_a_table(tmp_path):
    (tmp_path / "x.csv").write_text("a,b\n")
    _error(tmp_path / "x.csv")
    _error(tmp_path / "nothing_here")
    empty = tmp_path / "empty"
    empty.mkdir()
    _error(empty)


def test_manifest_names_the_table_and_must_be_the_label_stage(small_labels, tmp_path):
    import json
    import shutil

    folder = tmp_path / "lab"
    shutil.copytree(small_labels, folder)
    (folder / "labels.parquet").rename(folder / "pairs.parquet")
    (folder / "other.parquet").write_bytes(b"")
    manifest = json.loads((folder / "manifest.json").read_text())
    (folder / "manifest.json").write_text(json.dumps(dict(manifest, table="pairs.parquet")))
    assert load_labels(folder).path.name == "pairs.parquet"
    (folder / "manifest.json").write_text(json.dumps(dict(manifest, stage="ingest")))
    with pytest.raises(Exception, match="expected 'label'"):
        load_labels(folder)
