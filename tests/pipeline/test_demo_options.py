"""The demo's options: the shipped pipeline file, overrides and refusals (no flight)."""

import pytest

from ndp_cli.errors import InputDataError
from ndp_cli.pipeline.demo import PIPELINES, DemoOptions, load_demo_options


def test_shipped_demo_pipeline_trains_on_unbiased_labels_with_balanced_batches():
    o = load_demo_options(PIPELINES / "demo.toml")
    assert o.label_zero_phase and o.label_tau_s == 0.0  # central differences: no smoothing bias at the peak
    assert o.train_focus_weight == DemoOptions().train_focus_weight > 1.0
    assert o.campaign_s == DemoOptions().campaign_s and o.fly_gamma in o.gammas
    assert o.campaign_style == "cover" and o.plan.name == "paper_experiment.toml"  # designed from the plan
    assert o.diagnose and o.augmented_controllers == ("nmpc", "ndp-nmpc")  # the discrepancy loop closes in flight
    assert load_demo_options(PIPELINES / "demo.toml", campaign_s=60.0).campaign_s == 60.0


def test_demo_options_refuse_bad_values(tmp_path):
    bad = tmp_path / "demo.toml"
    bad.write_text("[demo]\nlabel_smoothing = 1\n")
    with pytest.raises(InputDataError, match="demo.label_smoothing"):
        load_demo_options(bad)
    with pytest.raises(InputDataError, match="campaign"):
        DemoOptions(campaign_s=10.0)
    with pytest.raises(InputDataError, match="campaign_style"):
        DemoOptions(campaign_style="pilots")
    with pytest.raises(InputDataError, match="augmented_controllers"):
        DemoOptions(controllers=("nmpc", "ndp-nmpc"), augmented_controllers=("nmpc-observer",))


def test_demo_flies_every_controller_and_refuses_other_sets():
    o = load_demo_options(PIPELINES / "demo.toml")
    assert o.controllers == ("nmpc", "nmpc-observer", "ndp-nmpc", "ndp-nmpc-adaptive") == DemoOptions().controllers
    assert o.fly_workers == 1
    for controllers in (("nmpc", "pid", "ndp-nmpc"), ("nmpc-observer", "ndp-nmpc"), ("nmpc", "ndp-nmpc", "nmpc")):
        with pytest.raises(InputDataError, match="field 'controllers'"):
            DemoOptions(controllers=controllers)
    for workers in (0, 1.5, True):
        with pytest.raises(InputDataError, match="field 'fly_workers'"):
            DemoOptions(fly_workers=workers)
