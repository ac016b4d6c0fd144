"""One chain of stages, in one order, for the demo, the swarm chain and the chain in any air.

campaign (``campaign/``: designed from the plan, or the paper's pilot style) -> ingest (``flight/``) ->
diagnose (``diagnose/``, optional: the own-vehicle effects it names are taken out of the labels) ->
label (``labels/``) -> train (``train/``) -> fly each controller in the lockstep SITL (``fly_<controller>/``),
and again with the augmented model where the diagnosis named one the NMPC can hold
(``fly_<controller>_augmented/``) -> ``ndp report`` (``report/``). Each stage is called as a Python
function and reads only the previous stage's artifact; nothing reads the SITL's truth. What differs
between chains is only :class:`ChainOptions`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ndp_cli.errors import InputDataError
from ndp_cli.pipeline.timing import StageTimer


@dataclasses.dataclass(frozen=True)
class ChainOptions:
    plan: Path
    campaign_s: float
    seed: int
    controllers: tuple[str, ...]  # flown in this order; a controller named ndp-* flies the trained model
    report_title: str
    campaign_style: str = "cover"  # "cover": designed from ``plan``; "paper": the pilots' passes
    campaign_vehicles: int = 2
    scenario: Path | None = None  # the SITL scenario every stage flies in (None: the built-in air)
    diagnose: bool = False
    label_zero_phase: bool = True
    label_tau_s: float | None = 0.0  # None: the label stage's default
    gammas: tuple[float, ...] = (4.0,)
    fly_gamma: float = 4.0
    neighbours: str | None = None  # the training loss (None: the training's default)
    train_focus_weight: float = 10.0
    train_inputs: str = "paper"  # the network's input set (ndp_cli.tables.INPUT_SETS)
    train_wake_speed_mps: float | None = None  # the "wake" inputs' speed (m/s); None: chosen from the labels
    rounds: int = 3
    fly_workers: int = 1  # >1: each controller's rounds as parallel tasks on the local executor
    augmented_controllers: tuple[str, ...] = ()  # flown again with the diagnosis's augmented model
    # True: the flights that need no trained model fly on a background process pool beside the campaign, the
    # diagnosis and the training, the others on every core once the model is there (the same numbers; not with
    # ``observe``, whose hooks need the flights in this process)
    overlap: bool = False


@dataclasses.dataclass(frozen=True)
class ChainResult:
    out: Path
    flown: dict[str, Any]  # controller -> FlyResult
    augmented: dict[str, Any] | None  # controller -> FlyResult flown with the augmented model (None: no
    # augmented model, or none of its effects for the NMPC to hold)
    diagnosis: Any | None  # the diagnose stage's result
    left_out: tuple[str, ...]  # effects of the augmented model left out of the NMPC (the network's part)
    coverage: dict[str, Any] | None
    report: Any
    stage_wall_s: dict[str, float]

    @property
    def summaries(self) -> dict[str, dict[str, Any]]:
        return {c: r.summary for c, r in self.flown.items()}

    @property
    def runs(self) -> list[Path]:
        return ([self.out / f"fly_{c}" for c in self.flown]
                + [self.out / f"fly_{c}_augmented" for c in self.augmented or {}])


def run_chain(out: Path, options: ChainOptions, progress: Callable[[str, str], None] | None = None,
              campaign_progress: Callable[[float, float], None] | None = None,
              observe: Callable[[str], dict[str, Any]] | None = None) -> ChainResult:
    """Every stage into ``out``; ``progress(stage, message)`` as each starts and ends (and per round flown),
    ``campaign_progress(simulated_s, total_s)`` during the campaign, ``observe(folder)`` the ``session_hook``
    and ``on_step`` of :func:`ndp_cli.fly.stage.fly` for each run flown one after another."""
    from ndp_cli.campaign.collect import CampaignOptions, run_campaign
    from ndp_cli.fly.controller import NETWORK_CONTROLLERS
    from ndp_cli.fly.options import FlyOptions
    from ndp_cli.fly.session import free_port_base
    from ndp_cli.fly.stage import fly as fly_stage
    from ndp_cli.labels.label import LabelOptions, label
    from ndp_cli.learn.schedules import FAST
    from ndp_cli.learn.sweep import TrainOptions, bundle_name, run_sweep
    from ndp_cli.logs.ingest import ingest
    from ndp_cli.report.stage import ReportOptions, build_report
    from ndp_cli.sim.scenario import load_scenario

    out.mkdir(parents=True, exist_ok=True)
    say = progress or (lambda stage, msg: None)
    timed = StageTimer(say)
    n = options.campaign_vehicles

    campaign_opts = CampaignOptions(duration_s=options.campaign_s, seed=options.seed, formats=("mcap",),
                                    style=options.campaign_style, vehicles=n,
                                    cover_plan=str(options.plan) if options.campaign_style == "cover" else None)
    scenario = load_scenario(options.scenario) if options.scenario is not None else None
    model = out / "train" / bundle_name(options.fly_gamma)

    def fly_options(controller: str, vehicle_file: Path | None, ignore: tuple[str, ...]) -> FlyOptions:
        return FlyOptions(controller=controller, model=model if controller in NETWORK_CONTROLLERS else None,
                          rounds=options.rounds, seed=options.seed, vehicle_file=vehicle_file,
                          ignore_effects=ignore, scenario=options.scenario)

    def folder_of(controller: str, vehicle_file: Path | None) -> str:
        return f"fly_{controller}" + ("_augmented" if vehicle_file is not None else "")

    def stage_of(controller: str, augmented_run: bool) -> str:
        return f"fly {controller}" + (" augmented" if augmented_run else "")

    def on_round_of(controller: str):
        def on_round(r: int, rm: dict) -> None:
            low = rm.get("lower_vehicle")
            z = rm["vehicles"].get(low, {}).get("metrics", {}).get("all.z_m", float("nan"))
            say(f"fly {controller}", f"round {r}: {low} z RMSE {100 * z:.2f} cm")
        return on_round

    def checked(controller: str, result):
        if not result.ok:  # no comparison from a run with a failsafe or an abort
            raise InputDataError(f"fly {controller} {result.status}: {'; '.join(result.failure)}", path=result.out)
        return result

    def fly(controller: str, vehicle_file: Path | None = None, ignore: tuple[str, ...] = ()):
        opts = fly_options(controller, vehicle_file, ignore)
        folder = folder_of(controller, vehicle_file)
        if options.fly_workers > 1:
            from ndp_cli.execution import make_executor
            from ndp_cli.fly.parallel import fly_rounds_on

            result = fly_rounds_on(make_executor("local", workers=options.fly_workers), options.plan,
                                   out / folder, opts, on_round=on_round_of(controller))
        else:
            result = fly_stage(options.plan, out / folder, opts, on_round=on_round_of(controller),
                               **(observe(folder) if observe is not None else {}))
        return checked(controller, result)

    overlap = options.overlap and observe is None
    pending: dict[tuple[str, bool], Any] = {}  # (controller, augmented) -> PendingRun, while its rounds fly

    def start(pool, controller: str, vehicle_file: Path | None = None, ignore: tuple[str, ...] = ()) -> None:
        from ndp_cli.fly.parallel import start_rounds

        timed.begin(stage_of(controller, vehicle_file is not None))
        pending[(controller, vehicle_file is not None)] = start_rounds(
            pool, options.plan, out / folder_of(controller, vehicle_file), fly_options(controller, vehicle_file,
                                                                                       ignore))

    def finish(controller: str, augmented_run: bool):
        run = pending.pop((controller, augmented_run))
        return timed.end(stage_of(controller, augmented_run), checked(controller, run.finish(on_round_of(controller))))

    def abandon_pending() -> None:
        for run in pending.values():
            run.abandon()
        pending.clear()

    with contextlib.ExitStack() as pools:
        pools.callback(abandon_pending)  # after the pools have stopped (callbacks run last to first)
        background = foreground = None
        if overlap:
            from ndp_cli.execution import TaskPool

            cores = os.cpu_count() or 1
            free = [c for c in options.controllers if c not in NETWORK_CONTROLLERS]
            free_augmented = [c for c in options.augmented_controllers if c not in NETWORK_CONTROLLERS]
            # at the machine's priority: a lower one would leave them for last on a busy machine, where they join
            # the chain's tail
            background = pools.enter_context(TaskPool(
                min(max(1, cores - 1), max(1, len(free + free_augmented) * options.rounds))))
            for c in free:
                start(background, c)
        campaign = timed("campaign", lambda: run_campaign(out / "campaign", campaign_opts, scenario,
                                                          port_bases=(free_port_base(n), free_port_base(n)),
                                                          progress=campaign_progress))
        timed("ingest", lambda: ingest([campaign.logs["mcap"]], out / "flight"))
        diagnosis = augmented = None
        if options.diagnose:
            from ndp_cli.diagnose.stage import diagnose

            diagnosis = timed("diagnose", lambda: diagnose(out / "flight", None, out / "diagnose"))
            augmented = diagnosis.augmented_model
            say("diagnose", f"named: {diagnosis.verdict}")
        ignore: tuple[str, ...] = ()
        fly_augmented = False
        if augmented is not None:
            from ndp_cli.control.model_effects import unusable_effects
            from ndp_cli.model.vehicle import load_vehicle

            aug_vehicle = load_vehicle(augmented)
            ignore = tuple(sorted(unusable_effects(aug_vehicle)))  # the downwash: the network's part
            fly_augmented = bool(set(aug_vehicle.effects) - set(ignore))
        if overlap and fly_augmented:
            for c in free_augmented:
                start(background, c, augmented, ignore)
        timed("label", lambda: label(out / "flight", out / "labels", options=LabelOptions(
            plots=False, zero_phase=options.label_zero_phase, tau_s=options.label_tau_s), model_file=augmented))
        loss = {} if options.neighbours is None else {"neighbours": options.neighbours}
        sweep = timed("train", lambda: run_sweep(
            out / "labels", out / "train",
            TrainOptions(gammas=tuple(options.gammas),
                         schedule=FAST.replace(focus_weight=options.train_focus_weight),
                         coverage_plan=str(options.plan), inputs=options.train_inputs,
                         wake_speed_mps=options.train_wake_speed_mps, **loss),
            on_done=lambda g, row, err: say("train", f"γ = {g:g} {'failed: ' + err if err else 'done'}")))
        if not (model / "model.npz").is_file():
            reasons = "; ".join(f"γ={f['gamma']}: {f['error']}" for f in sweep.failures) or "no bundle written"
            raise InputDataError(f"training γ = {options.fly_gamma} failed ({reasons})", path=out / "train")
        if overlap:
            from ndp_cli.execution import TaskPool

            networks = [c for c in options.controllers if c in NETWORK_CONTROLLERS]
            networks_augmented = ([c for c in options.augmented_controllers if c in NETWORK_CONTROLLERS]
                                  if fly_augmented else [])
            if networks or networks_augmented:
                foreground = pools.enter_context(TaskPool(min(max(options.fly_workers, os.cpu_count() or 1),
                                                              len(networks + networks_augmented) * options.rounds)))
                # the augmented model's rounds are the slowest (its effects in every step): first in, so that the
                # short rounds, not a long one, are left for one worker at the end
                for c in networks_augmented:
                    start(foreground, c, augmented, ignore)
                for c in networks:
                    start(foreground, c)
            flown = {c: finish(c, False) for c in options.controllers}
            after = {c: finish(c, True) for c in options.augmented_controllers} if fly_augmented else None
        else:
            flown = {c: timed(stage_of(c, False), lambda c=c: fly(c)) for c in options.controllers}
            after = ({c: timed(stage_of(c, True), lambda c=c: fly(c, augmented, ignore))
                      for c in options.augmented_controllers} if fly_augmented else None)
    coverage = sweep.coverage.to_dict() if sweep.coverage is not None else None
    result = ChainResult(out, flown, after, diagnosis, ignore, coverage, None, timed.walls)
    extra = [out / "diagnose"] if options.diagnose else []
    report = timed("report", lambda: build_report(
        result.runs + [out / "train"] + extra,
        ReportOptions(out=out / "report", baseline="nmpc", title=options.report_title)))
    return dataclasses.replace(result, report=report)
