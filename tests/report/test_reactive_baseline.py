"""The report against nmpc and against the reactive nmpc-observer, and the adapted gain over time."""

import json

import numpy as np
import pandas as pd
import pytest

from ndp_cli.report.stage import ReportOptions, build_report
from tests.report.synthetic import make_fly_run


def _add_adaptation(folder, gain_end):
    """Log a gain z ramp from 1 to ``gain_end`` (and fixed offset and drag) in every round of a run."""
    for table_path in sorted(folder.glob("rounds/round_*/tracking.parquet")):
        t = pd.read_parquet(table_path)
        n = len(t)
        for axis in "xyz":
            t[f"adapt_gain_{axis}"] = 1.0
            t[f"adapt_offset_{axis}_n"] = 0.0
            t[f"adapt_drag_{axis}_nspm"] = 0.0
        lower = (t.vehicle == "uav1").to_numpy()
        t.loc[lower, "adapt_gain_z"] = np.linspace(1.0, gain_end, int(lower.sum()))
        t["adapt_offset_z_n"] = 0.25
        t["adapt_drag_x_nspm"] = -0.4
        t["adapt_state"] = np.where(t.in_downwash_zone, 1.0, 2.0)
        t["adapt_fallbacks"] = 0.0
        assert len(t) == n
        t.to_parquet(table_path)
    summary = json.loads((folder / "summary.json").read_text())
    summary["adaptation_fallbacks"] = {"uav0": 0, "uav1": 2}
    (folder / "summary.json").write_text(json.dumps(summary))


def test_every_run_against_nmpc_and_against_the_observer(tmp_path):
    nmpc = make_fly_run(tmp_path / "fly_nmpc", "nmpc", [0.2, 0.2])
    obs = make_fly_run(tmp_path / "fly_obs", "nmpc-observer", [0.08, 0.08])
    ndp = make_fly_run(tmp_path / "fly_ndp", "ndp-nmpc", [0.04, 0.04])
    ada = make_fly_run(tmp_path / "fly_ada", "ndp-nmpc-adaptive", [0.02, 0.02])
    _add_adaptation(ada, 1.3)
    res = build_report([nmpc, obs, ndp, ada], ReportOptions(out=tmp_path / "report"))
    metrics = json.loads(res.metrics.read_text())
    assert metrics["baseline"] == "fly_nmpc"
    against = metrics["reductions_against"]["fly_obs"]  # found by its controller
    assert set(against) == {"fly_ndp", "fly_ada"}  # neither the baseline nor itself
    assert against["fly_ada"]["uav1"]["all.z_m"]["pct"] == pytest.approx(75.0)  # 100 (1 - 0.02 / 0.08)
    assert against["fly_ndp"]["uav1"]["all.z_m"]["pct"] == pytest.approx(50.0)
    assert metrics["reductions"]["fly_ada"]["uav1"]["all.z_m"]["pct"] == pytest.approx(90.0)
    md = res.markdown.read_text()
    assert "RMSE reduction against the baseline 'fly_obs'" in md
    assert "'fly_ada' " in md and "(0.25x)" in md  # the summary's ratio to the observer
    assert "figures/adaptation.png" in metrics["figures"] and (res.out / "figures" / "adaptation.png").is_file()
    row = next(line for line in md.splitlines() if line.startswith("| fly_ada") and "| uav1 |" in line
               and "1.300" in line)
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[2:7] == ["1.000", "1.000", "1.300", "0.250", "-0.400"]
    assert cells[-1] == "2"  # the fallbacks from the run's summary


def test_without_an_observer_or_an_adapting_run_the_report_is_as_before(tmp_path):
    nmpc = make_fly_run(tmp_path / "fly_nmpc", "nmpc", [0.2])
    ndp = make_fly_run(tmp_path / "fly_ndp", "ndp-nmpc", [0.05])
    res = build_report([nmpc, ndp], ReportOptions(out=tmp_path / "report"))
    metrics = json.loads(res.metrics.read_text())
    assert metrics["reductions_against"] == {}
    assert "figures/adaptation.png" not in metrics["figures"]
    assert "Online adaptation" not in res.markdown.read_text()
