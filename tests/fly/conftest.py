from pathlib import Path

import pytest

SHORT_PLAN = """
name = "short"
rounds = 1
control_rate_hz = 50.0
takeoff_s = 1.5
settle_s = 0.5
leg_s = 2.5
landing_height_m = 0.3
descent_s = 1.0

[room]
min_m = [-3.5, -2.0, 0.0]
max_m = [3.5, 2.0, 3.0]
margin_m = 0.1

[[vehicles]]
name = "uav0"
start_m = [-0.8, 0.0, 0.0]
waypoints_m = [[-0.8, 0.0, 1.0], [0.8, 0.0, 1.0], [-0.8, 0.0, 1.0]]

[[vehicles]]
name = "uav1"
start_m = [-1.6, 0.0, 0.0]
waypoints_m = [[-1.6, 0.0, 1.6], [1.6, 0.0, 1.6], [-1.6, 0.0, 1.6]]
"""


@pytest.fixture
def short_plan(tmp_path) -> Path:
    p = tmp_path / "short.toml"
    p.write_text(SHORT_PLAN)
    return p


def write_plan(tmp_path: Path, text: str, name: str = "plan.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p
