import os
import sys
from pathlib import Path

import pytest

# tests share the scripted flights of benchmarks/scripted (test and benchmark helpers, not the product)
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

os.environ.setdefault("MPLBACKEND", "Agg")
os.environ.setdefault("NDP_SITL_STRICT", "1")  # the SITL refuses and counts setpoints a strict PX4 would refuse


@pytest.fixture(scope="session")
def vehicle():
    from ndp_cli.model.vehicle import load_vehicle

    return load_vehicle()
