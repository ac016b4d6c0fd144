"""``ndp demo --scenario``: every stage of the chain flies in the scenario's air, and the record names it."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import pytest
from typer.testing import CliRunner

from ndp_cli.cli import app
from ndp_cli.pipeline import demo as demo_pipeline
from ndp_cli.sim.scenario import ScenarioError

AIR = demo_pipeline.PIPELINES / "air"


class _Stop(Exception):
    pass


def test_scenario_option_and_table_key_reach_the_chain(monkeypatch, tmp_path):
    seen = []

    def run_demo(options, progress=None, campaign_progress=None):
        seen.append(options)
        raise _Stop("captured")

    monkeypatch.setattr(demo_pipeline, "run_demo", run_demo)
    CliRunner().invoke(app, ["demo", "--scenario", str(AIR / "trailing.toml"), "--out", str(tmp_path / "d")])
    config = tmp_path / "cfg" / "demo.toml"
    config.parent.mkdir()
    (config.parent / "air.toml").write_text((AIR / "tilted.toml").read_text())
    config.write_text((demo_pipeline.PIPELINES / "demo.toml").read_text().replace(
        'plan = "paper_experiment.toml"', f'plan = "{demo_pipeline.DEFAULT_PLAN}"\nscenario = "air.toml"'))
    CliRunner().invoke(app, ["demo", "--config", str(config), "--out", str(tmp_path / "d")])
    assert [o.scenario for o in seen] == [AIR / "trailing.toml", config.parent / "air.toml"]
    assert demo_pipeline.load_demo_options(demo_pipeline.PIPELINES / "demo.toml").scenario is None


def test_a_bad_scenario_is_refused_before_anything_is_written(tmp_path):
    bad = tmp_path / "air.toml"
    bad.write_text('[disturbances.downwash]\nshape = "spiral"\n')
    res = CliRunner().invoke(app, ["demo", "--scenario", str(bad), "--out", str(tmp_path / "d")])
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert res.exit_code == 2 and len(lines) == 1 and "disturbances.downwash.shape" in lines[0], res.output
    assert not (tmp_path / "d").exists()
    with pytest.raises(ScenarioError, match="disturbances.downwash.shape"):
        demo_pipeline.run_demo(demo_pipeline.DemoOptions(out=tmp_path / "d", scenario=bad))
    assert not (tmp_path / "d").exists()


def test_the_campaign_and_every_flight_fly_in_the_scenario_and_the_record_names_the_air(monkeypatch, tmp_path):
    """The chain's stages stubbed: what each is handed (one stage after another: the stubs run in this process)."""
    import ndp_cli.campaign.collect as campaign
    import ndp_cli.diagnose.stage as diagnose_stage
    import ndp_cli.fly.stage as fly_stage
    import ndp_cli.labels.label as label_stage
    import ndp_cli.learn.sweep as sweep
    import ndp_cli.logs.ingest as ingest_stage

    scenario = AIR / "narrow_jet.toml"
    handed: dict[str, list] = {"campaign": [], "fly": []}

    def run_campaign(out, opts, scenario=None, **kwargs):
        handed["campaign"].append(scenario)
        return SimpleNamespace(logs={"mcap": Path(out) / "campaign.mcap"})

    def run_sweep(labels, out, options, on_done=None):
        (Path(out) / sweep.bundle_name(4.0)).mkdir(parents=True)
        (Path(out) / sweep.bundle_name(4.0) / "model.npz").write_bytes(b"")
        return SimpleNamespace(failures=[], coverage=None)

    def fly(plan, out, opts, on_round=None, **kwargs):
        handed["fly"].append(opts)
        raise _Stop("flown")

    monkeypatch.setattr(campaign, "run_campaign", run_campaign)
    monkeypatch.setattr(ingest_stage, "ingest", lambda logs, out: None)
    monkeypatch.setattr(diagnose_stage, "diagnose", lambda flights, vehicle, out: SimpleNamespace(
        augmented_model=None, verdict="downwash"))
    monkeypatch.setattr(label_stage, "label", lambda *a, **k: None)
    monkeypatch.setattr(sweep, "run_sweep", run_sweep)
    monkeypatch.setattr(fly_stage, "fly", fly)
    with pytest.raises(_Stop):
        demo_pipeline.run_demo(demo_pipeline.DemoOptions(out=tmp_path / "d", scenario=scenario, overlap=False))
    (campaign_scenario,) = handed["campaign"]
    assert campaign_scenario.disturbances.downwash.shape == "narrow_jet"
    assert [o.scenario for o in handed["fly"]] == [scenario]
    assert demo_pipeline.air_of(scenario) == {
        "name": "narrow_jet.toml (narrow_jet)", "scenario": str(scenario), "shape": "narrow_jet",
        "downwash_scale": 1.0, "downwash_bundle": None, "downwash_enabled": True}
    assert demo_pipeline.air_of(None)["name"] == "the built-in air"
    assert demo_pipeline.air_of(demo_pipeline.PIPELINES / "sitl_downwash_1.3.toml")["name"] == \
        "sitl_downwash_1.3.toml (formula x1.3)"
    handed["campaign"].clear()
    with pytest.raises(_Stop):
        demo_pipeline.run_demo(demo_pipeline.DemoOptions(out=tmp_path / "e", overlap=False))
    assert handed["campaign"] == [None] and handed["fly"][-1].scenario is None  # the built-in air, as before
