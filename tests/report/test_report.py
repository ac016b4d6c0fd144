"""The report stage end to end on synthetic fly runs with closed-form numbers, and its bad inputs."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
import synthetic  # noqa: E402

from ndp_cli.errors import NdpError  # noqa: E402
from ndp_cli.report.stage import ReportOptions, build_report  # noqa: E402

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
BASE_SAGS = [0.2, 0.22, 0.18]
NDP_SAGS = [0.05, 0.055, 0.045]


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("runs")
    base = synthetic.make_fly_run(root / "nmpc", "nmpc", BASE_SAGS)
    ndp = synthetic.make_fly_run(root / "ndp", "ndp-nmpc", NDP_SAGS, bump_m=0.03, missed=1)
    return base, ndp


@pytest.fixture(scope="module")
def report(two_runs, tmp_path_factory):
    out = tmp_path_factory.mktemp("rep") / "report"
    return build_report(list(two_runs), ReportOptions(out=out))


def test_report_numbers_have_closed_form_answers(report):
    doc = json.loads(report.metrics.read_text())
    n_in, n_bump, n = synthetic.zone_fraction()
    assert doc["baseline"] == "nmpc" and doc["lower_vehicle"] == "uav1"
    base = doc["runs"]["nmpc"]["vehicles"]["uav1"]["over_rounds"]
    assert base["inside_zone.z_m"]["mean"] == pytest.approx(0.2)
    assert base["inside_zone.z_m"]["min"] == pytest.approx(0.18)
    assert base["all.z_m"]["mean"] == pytest.approx(np.mean([s * math.sqrt(n_in / n) for s in BASE_SAGS]))
    assert base["outside_zone.z_m"]["max"] == 0.0
    red = doc["reductions"]["ndp"]["uav1"]
    assert red["inside_zone.z_m"]["pct"] == pytest.approx(75.0)
    assert red["inside_zone.z_m"]["min_pct"] == pytest.approx(100 * (1 - 0.055 / 0.2))
    assert red["inside_zone.z_m"]["max_pct"] == pytest.approx(100 * (1 - 0.045 / 0.2))
    ndp_z = [math.sqrt((n_in * s**2 + n_bump * 0.03**2) / n) for s in NDP_SAGS]
    base_z = np.mean([s * math.sqrt(n_in / n) for s in BASE_SAGS])
    (head,) = doc["headline"]
    assert head["vehicle"] == "uav1" and head["run"] == "ndp"
    assert head["z_rmse_m"] == pytest.approx(np.mean(ndp_z))
    assert head["reduction_pct"] == pytest.approx(100 * (1 - np.mean(ndp_z) / base_z))
    ndp = doc["runs"]["ndp"]["vehicles"]["uav1"]
    assert ndp["over_rounds"]["jump.jump_m"]["mean"] == pytest.approx(0.03)
    assert doc["runs"]["nmpc"]["vehicles"]["uav1"]["over_rounds"]["jump.jump_m"]["mean"] == 0.0
    assert ndp["per_round"]["round_01"]["solver"]["deadlines_missed"] == 1
    assert ndp["per_round"]["round_01"]["solver"]["median_us"] == 600.0
    assert ndp["per_round"]["round_01"]["zone_fraction"] == pytest.approx(n_in / n)
    # the upper vehicle never enters a zone: NaN written as null (strict JSON)
    assert doc["runs"]["nmpc"]["vehicles"]["uav0"]["over_rounds"]["inside_zone.z_m"]["mean"] is None
    json.loads(report.metrics.read_text(), parse_constant=lambda c: pytest.fail(f"non-JSON constant {c}"))


def test_report_files_tables_and_figures(report):
    names = {p.name for p in report.figures}
    assert {"fig7_uav1.png", "fig7_uav0.png", "error_uav1.png", "solver_time.png"} <= names
    for p in report.figures:
        assert p.read_bytes()[:8] == PNG_MAGIC
    md = report.markdown.read_text()
    assert "75.00 % [72.50, 77.50]" in md  # inside-zone z reduction with its range over rounds
    assert "(figures/fig7_uav1.png)" in md
    for link in ("figures/fig7_uav1.png", "figures/solver_time.png"):
        assert (report.out / link).is_file()
    html = report.html.read_text()
    assert html.count("data:image/png;base64,") == len(report.figures)
    assert 'src="figures' not in html and "http" not in html  # self-contained
    assert "75.00 % [72.50, 77.50]" in html
    assert (report.out / "manifest.json").is_file()


def test_report_is_deterministic(two_runs, report, tmp_path):
    again = build_report(list(two_runs), ReportOptions(out=tmp_path / "again"))
    for name in ("metrics.json", "report.md", "index.html"):
        assert (again.out / name).read_bytes() == (report.out / name).read_bytes(), name
    assert [p.name for p in again.figures] == [p.name for p in report.figures]
    for a, b in zip(again.figures, report.figures, strict=True):
        assert a.read_bytes() == b.read_bytes(), a.name


def test_baseline_by_name_and_unknown_baseline(two_runs, tmp_path):
    r = build_report(list(two_runs), ReportOptions(out=tmp_path / "r", baseline="ndp-nmpc"))
    assert r.baseline == "ndp"
    assert r.headlines[0].reduction_pct < 0  # the nmpc run is worse than the ndp baseline
    with pytest.raises(NdpError, match=r"baseline 'pid' is not among the runs \(known: ndp, ndp-nmpc, nmpc\)"):
        build_report(list(two_runs), ReportOptions(out=tmp_path / "x", baseline="pid"))
    assert not (tmp_path / "x").exists()


def _copy_run(src: Path, dst: Path) -> Path:
    import shutil

    shutil.copytree(src, dst)
    return dst


def _old_report(tmp_path: Path) -> Path:
    """An earlier report folder (its manifest says ndp wrote it, so a new report may replace it)."""
    from ndp_cli.artifacts import make_manifest, write_json_atomic

    old = tmp_path / "out"
    old.mkdir()
    (old / "index.html").write_text("old")
    write_json_atomic(old / "manifest.json", make_manifest("report", 1))
    return old


@pytest.mark.parametrize(
    ("damage", "message"),
    [
        (lambda run: (run / "rounds/round_02/tracking.parquet").unlink(), "round_02/tracking.parquet: missing"),
        (lambda run: (run / "rounds/round_02/tracking.parquet").write_bytes(b"garbage"), "unreadable table"),
        (lambda run: (run / "rounds/round_01/log.mcap").unlink(), "round_01: missing flight log"),
        (lambda run: (run / "rounds/round_01/log.mcap").write_bytes(b"not mcap"), "not an MCAP file"),
        (lambda run: (run / "manifest.json").write_text("{"), "unreadable JSON"),
    ],
)
def test_bad_run_folders_give_one_line_errors_and_keep_the_old_report(two_runs, tmp_path, damage, message):
    run = _copy_run(two_runs[1], tmp_path / "ndp")
    damage(run)
    old = _old_report(tmp_path)
    with pytest.raises(NdpError, match=message) as exc:
        build_report([two_runs[0], run], ReportOptions(out=old))
    assert "\n" not in str(exc.value)
    assert (old / "index.html").read_text() == "old"


def test_rounds_with_different_references_are_refused(two_runs, tmp_path):
    run = _copy_run(two_runs[0], tmp_path / "nmpc")
    synthetic.tracking_table(0.2, ref_shift_m=0.3).to_parquet(run / "rounds/round_03/tracking.parquet")
    with pytest.raises(
        NdpError,
        match=r"round_03/tracking.parquet: field 'ref_pz_m': round round_03 of vehicle "
        r"'uav1' flies a different reference than round_01 \(0.300 m apart",
    ):
        build_report([run], ReportOptions(out=tmp_path / "r"))


def test_missing_column_is_named(tmp_path):
    df = synthetic.tracking_table(0.1).drop(columns=["ref_pz_m"])
    df.to_parquet(tmp_path / "flight.parquet")
    with pytest.raises(NdpError, match="flight.parquet: field 'ref_pz_m': missing column"):
        build_report([tmp_path / "flight.parquet"], ReportOptions(out=tmp_path / "r"))


def test_failure_while_writing_keeps_the_old_report(two_runs, tmp_path, monkeypatch):
    from ndp_cli.report import figures

    old = _old_report(tmp_path)

    def boom(*args, **kwargs):
        raise RuntimeError("disk full")

    monkeypatch.setattr(figures, "solver_histogram", boom)
    with pytest.raises(RuntimeError):
        build_report(list(two_runs), ReportOptions(out=old))
    assert (old / "index.html").read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]  # no staging folder left behind


def test_plain_tracking_log_without_zone_column(tmp_path):
    """A flight from another stack: zone from the references, times on its own clock, CSV accepted."""
    df = synthetic.tracking_table(0.1, t0_s=1234.5).drop(columns=["in_downwash_zone", "deadline_missed"])
    df.to_csv(tmp_path / "other_stack.csv", index=False)
    r = build_report([tmp_path / "other_stack.csv"], ReportOptions(out=tmp_path / "r", deadline_us=500.0))
    doc = json.loads(r.metrics.read_text())
    n_in, _, n = synthetic.zone_fraction()
    veh = doc["runs"]["other_stack"]["vehicles"]["uav1"]["per_round"]["round_01"]
    assert veh["inside_zone"]["z_m"] == pytest.approx(0.1)
    assert veh["zone_fraction"] == pytest.approx(n_in / n)
    assert veh["solver"]["deadlines_missed"] == 0
    assert doc["baseline"] is None and doc["headline"] == []
    assert "No baseline" in r.markdown.read_text()


def test_flight_table_with_a_separate_reference_on_another_clock(tmp_path):
    """A flight from another stack: flown positions and a reference table stamped 0.25 s apart."""
    df = synthetic.tracking_table(0.1)
    flight = df[["vehicle", "t_s", "px_m", "py_m", "pz_m"]].assign(t_s=df["t_s"] + 10.25)
    ref = df[["vehicle", "t_s", "ref_px_m", "ref_py_m", "ref_pz_m"]].assign(t_s=df["t_s"] + 10.0)
    flight.to_parquet(tmp_path / "flight.parquet")
    ref.to_csv(tmp_path / "reference.csv", index=False)
    opts = ReportOptions(out=tmp_path / "r", reference=tmp_path / "reference.csv", max_offset_s=1.0)
    doc = json.loads(build_report([tmp_path / "flight.parquet"], opts).metrics.read_text())
    run = doc["runs"]["flight"]
    assert run["reference_offset_s"]["round_01"]["uav1"] == pytest.approx(0.25, abs=2e-3)
    lower = run["vehicles"]["uav1"]["per_round"]["round_01"]
    assert lower["outside_zone"]["x_m"] < 0.01  # a 0.25 s clock error would give 0.25 m in x
    assert lower["inside_zone"]["z_m"] == pytest.approx(0.1, abs=0.01)
    with pytest.raises(NdpError, match="reference.csv: field 'ref_pz_m': missing column"):
        ref.drop(columns=["ref_pz_m"]).to_csv(tmp_path / "reference.csv", index=False)
        build_report([tmp_path / "flight.parquet"], opts)
