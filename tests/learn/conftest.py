import pytest

from ndp_cli.learn.synthetic import SyntheticOptions, write_synthetic_labels


@pytest.fixture(scope="session")
def small_labels(tmp_path_factory):
    """A small synthetic label folder (about 1,700 rows) from the known field."""
    return write_synthetic_labels(tmp_path_factory.mktemp("labels"), SyntheticOptions(n_passes=10, rate_hz=30.0))
