"""The lockstep SITL served in the client's thread gives the SITL process's streams and truth to the last bit."""

import numpy as np
import pandas as pd

from ndp_cli.control.pilot import PositionPilot, Reference
from ndp_cli.fly.session import free_port_base
from ndp_cli.sim.lockstep import fly_references
from ndp_cli.sim.scenario import Scenario

STREAMS = ("odometry", "imu", "esc", "setpoint", "battery")


def _flight(folder, sitl_process):
    scenario = Scenario(vehicles=2, seed=4, initial_positions_m=((0.0, 0.0, 0.0), (0.3, 0.0, 0.0)))
    targets = (np.array([0.0, 0.0, 1.0]), np.array([0.3, 0.0, 1.6]))
    references = [lambda t, p=p: Reference(p * min(1.0, t / 2.0), p / 2.0 * (t < 2.0), np.zeros(3), 0.0)
                  for p in targets]
    folder.mkdir()
    report = folder / "report.json"
    streams = fly_references(scenario, references, 3.0, folder / "truth.parquet",
                             pilots=[PositionPilot(), PositionPilot()],
                             port_bases=(free_port_base(2), free_port_base(2)), land_timeout_s=4.0,
                             report_path=report, sitl_process=sitl_process)
    return streams, pd.read_parquet(folder / "truth.parquet"), report


def _arrays(stream):
    return {k: np.asarray(v) for k, v in vars(stream).items() if isinstance(v, (np.ndarray, list))}


def test_the_sitl_in_this_thread_gives_the_sitl_process_bits(tmp_path):
    inline, inline_truth, inline_report = _flight(tmp_path / "inline", False)
    process, process_truth, process_report = _flight(tmp_path / "process", True)
    assert inline_truth.shape[0] > 400 and inline_truth.equals(process_truth)
    assert (tmp_path / "inline" / "truth.parquet").read_bytes() == (tmp_path / "process" / "truth.parquet").read_bytes()
    for a, b in zip(inline, process, strict=True):
        assert a.ns == b.ns
        for name in STREAMS:
            sa, sb = _arrays(getattr(a, name)), _arrays(getattr(b, name))
            assert sa.keys() == sb.keys() and sa
            for key in sa:
                assert np.array_equal(sa[key], sb[key], equal_nan=True), (name, key)
        assert len(a.odometry.t_s) > 250  # telemetry at 100 Hz over the flight and the landing
    assert inline_report.is_file() and process_report.is_file()
