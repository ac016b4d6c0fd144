import pytest

from ndp_cli.learn.synthetic import SyntheticOptions, write_synthetic_labels


@pytest.fixture(scope="session")
def small_labels(tmp_path_factory):
    """A small synthetic label folder (about 1,700 rows) from the known field."""
    return write_synthetic_labels(tmp_path_factory.mktemp("labels"), SyntheticOptions(n_passes=10, rate_hz=30.0))


def train_one_bundle(labels, folder, inputs: str):
    """γ 4, a 32-32 network and 300 steps on ``labels`` with the input set ``inputs``; the loaded bundle."""
    from ndp_cli.learn.schedules import FAST
    from ndp_cli.learn.sweep import TrainOptions, run_sweep
    from ndp_cli.model.bundle import load_bundle

    short = FAST.replace(min_steps=300, max_steps=300)
    run_sweep(labels, folder / "t", TrainOptions(gammas=(4.0,), schedule=short, workers=1, hidden=(32, 32),
                                                 inputs=inputs))
    return load_bundle(folder / "t" / "gamma_4")


def write_label_table(table, folder):
    """``table`` as ``folder/labels.parquet``; its path."""
    path = folder / "labels.parquet"
    table.to_parquet(path)
    return path
