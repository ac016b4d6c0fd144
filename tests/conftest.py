import os

import pytest

os.environ.setdefault("MPLBACKEND", "Agg")


@pytest.fixture(scope="session")
def vehicle():
    from ndp_cli.model.vehicle import load_vehicle

    return load_vehicle()
