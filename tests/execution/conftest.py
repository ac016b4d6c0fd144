import pytest

from ndp_cli.learn.synthetic import SyntheticOptions, write_synthetic_labels


@pytest.fixture(scope="session")
def tiny_labels(tmp_path_factory):
    """A small synthetic label folder from the learning stage's known field."""
    return write_synthetic_labels(tmp_path_factory.mktemp("labels"), SyntheticOptions(n_passes=6, rate_hz=20.0))


@pytest.fixture(scope="session")
def ray_local():
    """A real local Ray head on loopback with two worker CPUs, shut down after the session."""
    ray = pytest.importorskip("ray", reason="the ray extra is not installed: pip install -e '.[ray]'")
    ray.init(num_cpus=2, include_dashboard=False, logging_level="ERROR", log_to_driver=False,
             _node_ip_address="127.0.0.1")
    yield ray
    ray.shutdown()
