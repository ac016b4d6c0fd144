"""ndp diagnose on the real Crazyflie flights: the vehicle flying under a neighbour has its downwash named first.

Under the neighbour the lower vehicle's PWM residual is -33 to -80 mN (10-25 % of its weight) against a few mN
apart; a global effect (mass, thrust coefficient, a bias) must not be named for it. Measured with the labels'
thrust model (a motor at its floor makes no thrust, the fitted lag): December 11 swap, cf50 downwash (then
force_bias, linear_drag), removing 66 % of the cross-validated residual; December 20 swap, cf50 downwash (then
rotor_drag) 55 % and cf51 downwash_plume (then linear_drag, battery_sag) 72 %. Their held-out fifths hold few
passes under the neighbour (December 11: about 0 %, not judged). Runs when ``../shared/realdata/crazyflie_dev`` is
present.
"""

from pathlib import Path

import pytest

from ndp_cli.diagnose.stage import DiagnoseOptions, diagnose

DATA = Path(__file__).resolve().parents[3] / "shared" / "realdata" / "crazyflie_dev"
pytestmark = [
    pytest.mark.realdata,
    pytest.mark.skipif(not (DATA / "CARD.md").is_file(), reason=f"the real development set is not at {DATA}"),
]


def _diagnose(tmp_path, folder, run, lower):
    from ndp_cli.logs.ingest import IngestOptions, ingest

    text = (DATA / "map.toml").read_text().replace("[time]", "[vehicle]\nfile_pattern = '^(cf\\d+)_'\n\n[time]", 1)
    text += "".join(f'rotor{i}_cmd = {{ column = "u{i}[PWM]" }}\n' for i in range(1, 5))
    (tmp_path / "map.toml").write_text(text)
    files = sorted((DATA / "flights" / folder).glob(f"*_{run}.csv"))
    flight = ingest(files, tmp_path / "flight", IngestOptions(
        csv_map=tmp_path / "map.toml", vehicle_file=DATA / "vehicle.toml", refine_clock=True,
        clock_cue="onsets")).out
    return diagnose(flight, DATA / "vehicle.toml", tmp_path / "diag",
                    options=DiagnoseOptions(figures=False, vehicle_name=lower))


@pytest.mark.parametrize(("folder", "run", "lower"), [
    ("19_12_11_2019_swap_small_small", "02", "cf50"),
    ("20_12_20_2019_swap_sss", "00", "cf50"),
    ("20_12_20_2019_swap_sss", "00", "cf51"),
])
def test_the_vehicle_under_a_neighbour_is_found_in_its_downwash(tmp_path, folder, run, lower):
    res = _diagnose(tmp_path, folder, run, lower)
    names = [e.name for e in res.named]
    assert names and names[0] in ("downwash", "downwash_plume"), res.verdict
    first = res.named[0]
    assert first.cv_gain >= 0.5  # it removes most of the cross-validated residual (measured 0.55-0.65)
    for p in first.parameters.values():
        lo, hi = p["range"]
        assert lo < p["value"] < hi


@pytest.mark.parametrize(("run", "lower"), [
    ("01", "cf51"),  # under cf50: -39.9 mN by the labels on 270 samples
    pytest.param("00", "cf52", marks=pytest.mark.xfail(strict=True, reason=(
        "under cf50 -30.1 mN on 92 samples (under a second of flight): the kernel removes 26 % where it acts, "
        "yet the BIC does not prefer it (delta BIC +6.3; +2.7 even on the samples where it acts, whose effective "
        "size is 14); mass_error is named first"))),
])
def test_the_random_walks_name_the_downwash_first_under_the_neighbour(tmp_path, run, lower):
    """The December 20 three-vehicle random walks, read with the labels' thrust model (a motor at its floor makes no
    thrust, the fitted lag): the vehicle under a neighbour with at least 30 mN of residual there has its downwash
    named first, not a global effect. Measured: random walk 01, cf51 downwash (core at its point-source limit,
    held-out gain 0.21), then linear_drag and mass_error for the residual apart from every neighbour."""
    res = _diagnose(tmp_path, "20_12_20_2019_random_walk_sss", run, lower)
    first = res.named[0] if res.named else None
    assert first is not None and first.family == "downwash", res.verdict
    assert res.summary["thrust_model"][lower]["floor_samples"] > 0  # the labels' model of a stopped motor
    assert first.heldout_variance_explained > 0.1
    for p in first.parameters.values():
        lo, hi = p["range"]
        assert lo < p["value"] < hi or "limit" in p
