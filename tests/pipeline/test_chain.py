"""The demo and the swarm chain run the one list of stages of ``pipeline/chain.py``, each with its own options.

Every stage is stubbed: the test records the order in which they are called and what each is handed.
"""

from pathlib import Path
from types import SimpleNamespace

import pytest

from ndp_cli.pipeline import demo as demo_pipeline
from ndp_cli.pipeline import swarm as swarm_pipeline


class _Stop(Exception):
    pass


@pytest.fixture
def calls(monkeypatch):
    import ndp_cli.campaign.collect as campaign
    import ndp_cli.diagnose.stage as diagnose_stage
    import ndp_cli.fly.stage as fly_stage
    import ndp_cli.labels.label as label_stage
    import ndp_cli.learn.sweep as sweep
    import ndp_cli.logs.ingest as ingest_stage
    import ndp_cli.report.stage as report_stage

    seen: list[tuple[str, object]] = []

    def run_campaign(out, opts, scenario=None, **kwargs):
        seen.append(("campaign", opts))
        return SimpleNamespace(logs={"mcap": Path(out) / "campaign.mcap"})

    def run_sweep(labels, out, options, on_done=None):
        seen.append(("train", options))
        for gamma in options.gammas:
            (Path(out) / sweep.bundle_name(gamma)).mkdir(parents=True)
            (Path(out) / sweep.bundle_name(gamma) / "model.npz").write_bytes(b"")
        return SimpleNamespace(failures=[], coverage=None)

    def fly(plan, out, opts, on_round=None, **kwargs):
        seen.append(("fly", opts))
        return SimpleNamespace(ok=True, summary={"controller": opts.controller})

    def build_report(runs, opts):
        seen.append(("report", [Path(r).name for r in runs]))
        raise _Stop

    monkeypatch.setattr(campaign, "run_campaign", run_campaign)
    monkeypatch.setattr(ingest_stage, "ingest", lambda logs, out: seen.append(("ingest", Path(out).name)))
    monkeypatch.setattr(diagnose_stage, "diagnose", lambda flights, vehicle, out: seen.append(
        ("diagnose", Path(out).name)) or SimpleNamespace(augmented_model=None, verdict="downwash"))
    monkeypatch.setattr(label_stage, "label", lambda flights, out, options=None, model_file=None: seen.append(
        ("label", options)))
    monkeypatch.setattr(sweep, "run_sweep", run_sweep)
    monkeypatch.setattr(fly_stage, "fly", fly)
    monkeypatch.setattr(report_stage, "build_report", build_report)
    return seen


def test_the_demo_and_the_swarm_chain_run_one_list_of_stages_with_their_options(calls, tmp_path):
    with pytest.raises(_Stop):
        demo_pipeline.run_demo(demo_pipeline.DemoOptions(out=tmp_path / "demo", overlap=False))
    demo = list(calls)
    calls.clear()
    with pytest.raises(_Stop):
        swarm_pipeline.run_swarm(swarm_pipeline.SwarmOptions(out=tmp_path / "swarm"))
    swarm = list(calls)

    assert [s for s, _ in demo] == ["campaign", "ingest", "diagnose", "label", "train"] + ["fly"] * 4 + ["report"]
    assert [s for s, _ in swarm] == ["campaign", "ingest", "label", "train", "fly", "fly", "report"]
    (_, demo_campaign), (_, swarm_campaign) = demo[0], swarm[0]
    assert (demo_campaign.style, demo_campaign.vehicles) == ("cover", 2)
    assert (swarm_campaign.style, swarm_campaign.vehicles) == ("cover", 3)  # pipelines/stack3.toml
    demo_train, swarm_train = dict(demo)["train"], dict(swarm)["train"]
    assert (demo_train.gammas, demo_train.neighbours) == ((4.0, 0.0), "pairs")
    assert (swarm_train.gammas, swarm_train.neighbours) == ((4.0,), "sum")
    assert demo_train.schedule.focus_weight == swarm_train.schedule.focus_weight == 10.0
    assert [o.controller for s, o in demo if s == "fly"] == ["nmpc", "nmpc-observer", "ndp-nmpc", "ndp-nmpc-adaptive"]
    assert [o.model is not None for s, o in swarm if s == "fly"] == [False, True]
    assert dict(demo)["report"] == ["fly_nmpc", "fly_nmpc-observer", "fly_ndp-nmpc", "fly_ndp-nmpc-adaptive", "train",
                                    "diagnose"]
    assert dict(swarm)["report"] == ["fly_nmpc", "fly_ndp-nmpc", "train"]
    assert dict(demo)["label"].zero_phase and dict(demo)["label"].tau_s == 0.0 == dict(swarm)["label"].tau_s


def test_the_overlapped_demo_starts_each_flight_once_its_inputs_exist(calls, monkeypatch, tmp_path):
    """Flights that need no model start before the campaign (the augmented nmpc once the diagnosis has named an
    effect the NMPC holds), the network's flights after training (the augmented model's, the slowest, first); every
    run is assembled in the chain's order."""
    import ndp_cli.execution as execution
    import ndp_cli.fly.parallel as parallel

    aug = tmp_path / "augmented_model.toml"
    aug.write_text("")
    monkeypatch.setattr("ndp_cli.diagnose.stage.diagnose", lambda flights, vehicle, out: calls.append(
        ("diagnose", Path(out).name)) or SimpleNamespace(augmented_model=aug, verdict="rotor_drag"))
    monkeypatch.setattr("ndp_cli.model.vehicle.load_vehicle", lambda path: SimpleNamespace(
        effects={"rotor_drag": {}, "downwash": {}}))
    monkeypatch.setattr("ndp_cli.control.model_effects.unusable_effects", lambda vehicle: {"downwash"})
    pools = []

    class Pool:
        def __init__(self, workers):
            self.workers = workers
            pools.append(self)

        def __enter__(self):
            calls.append(("pool", len(pools) - 1))
            return self

        def __exit__(self, *exc):
            calls.append(("pool closed", pools.index(self)))

    class Run:
        def __init__(self, pool, out, opts):
            self.pool, self.out, self.opts = pool, Path(out), opts

        def finish(self, on_round=None):
            calls.append(("finish", self.out.name))
            return SimpleNamespace(ok=True, summary={"controller": self.opts.controller}, out=self.out)

        def abandon(self):
            calls.append(("abandon", self.out.name))

    def start_rounds(pool, plan, out, opts):
        calls.append(("start", (Path(out).name, pools.index(pool), opts.ignore_effects)))
        return Run(pool, out, opts)

    monkeypatch.setattr(execution, "TaskPool", Pool)
    monkeypatch.setattr(parallel, "start_rounds", start_rounds)
    with pytest.raises(_Stop):
        demo_pipeline.run_demo(demo_pipeline.DemoOptions(out=tmp_path / "demo"))
    steps = [(s, v) for s, v in calls if s not in ("label", "train", "report")] + [("report", dict(calls)["report"])]
    assert steps[:6] == [("pool", 0), ("start", ("fly_nmpc", 0, ())), ("start", ("fly_nmpc-observer", 0, ())),
                         ("campaign", steps[3][1]), ("ingest", "flight"), ("diagnose", "diagnose")]
    assert steps[6:12] == [("start", ("fly_nmpc_augmented", 0, ("downwash",))), ("pool", 1),
                           ("start", ("fly_ndp-nmpc_augmented", 1, ("downwash",))),  # the slowest rounds first
                           ("start", ("fly_ndp-nmpc", 1, ())), ("start", ("fly_ndp-nmpc-adaptive", 1, ())),
                           ("finish", "fly_nmpc")]
    assert [v for s, v in steps if s == "finish"] == ["fly_nmpc", "fly_nmpc-observer", "fly_ndp-nmpc",
                                                      "fly_ndp-nmpc-adaptive", "fly_nmpc_augmented",
                                                      "fly_ndp-nmpc_augmented"]
    assert [s for s, _ in calls].index("train") < calls.index(("start", ("fly_ndp-nmpc", 1, ())))
    assert steps[-3:-1] == [("pool closed", 1), ("pool closed", 0)] and not any(s == "abandon" for s, _ in steps)
    assert steps[-1] == ("report", ["fly_nmpc", "fly_nmpc-observer", "fly_ndp-nmpc", "fly_ndp-nmpc-adaptive",
                                    "fly_nmpc_augmented", "fly_ndp-nmpc_augmented", "train", "diagnose"])


def test_a_failed_stage_gives_up_the_flights_already_started(calls, monkeypatch, tmp_path):
    import ndp_cli.campaign.collect as campaign
    import ndp_cli.execution as execution
    import ndp_cli.fly.parallel as parallel

    class Pool:
        def __init__(self, workers):
            pass

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            calls.append(("pool closed", None))

    def start_rounds(pool, plan, out, opts):
        return SimpleNamespace(abandon=lambda: calls.append(("abandon", Path(out).name)))

    def run_campaign(out, opts, scenario=None, **kwargs):
        raise _Stop

    monkeypatch.setattr(execution, "TaskPool", Pool)
    monkeypatch.setattr(parallel, "start_rounds", start_rounds)
    monkeypatch.setattr(campaign, "run_campaign", run_campaign)
    with pytest.raises(_Stop):
        demo_pipeline.run_demo(demo_pipeline.DemoOptions(out=tmp_path / "demo"))
    assert calls == [("pool closed", None), ("abandon", "fly_nmpc"), ("abandon", "fly_nmpc-observer")]
