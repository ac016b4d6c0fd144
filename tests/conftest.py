import os

import pytest

os.environ.setdefault("MPLBACKEND", "Agg")
os.environ.setdefault("NDP_SITL_STRICT", "1")  # the SITL refuses and counts setpoints a strict PX4 would refuse


@pytest.fixture(scope="session")
def vehicle():
    from ndp_cli.model.vehicle import load_vehicle

    return load_vehicle()
