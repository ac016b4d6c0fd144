"""The rounds of a run as independent lockstep SITL tasks on an executor: the same run folder as a sequential run."""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ndp_cli.artifacts import atomic_dir
from ndp_cli.errors import InputDataError, NdpError
from ndp_cli.fly import outputs
from ndp_cli.fly.options import TASK_FIELDS, FlyOptions, FlyResult, effective_plan
from ndp_cli.fly.run_folder import STAGE, WroteBeside, is_complete_run, move_beside, owned_inputs, write_run_files
from ndp_cli.fly.session import controller_model, predictor_for
from ndp_cli.plan.files import load_plan


def fly_rounds_on(executor: Any, plan_path: str | Path, out: str | Path, options: FlyOptions = FlyOptions(),
                  on_round: Callable[[int, dict[str, Any]], None] | None = None, *,
                  overwrite: bool = False) -> FlyResult:
    """Fly each round as an independent lockstep SITL task on ``executor``; the same run folder as :func:`fly`.

    Rounds are deterministic for their seed, so the numbers equal a sequential
    :func:`fly` of the same rounds. Needs the in-process lockstep SITL. Every round
    flies (they run at once); a round that ended in a failsafe or abort, or a task
    that failed, makes the run "failed", and a failed run goes beside a complete
    one at ``out`` as :func:`fly` does. When no round could be flown at all the
    error is the whole answer and nothing is written.
    """
    return start_rounds(executor, plan_path, out, options, overwrite=overwrite).finish(on_round)


def start_rounds(executor: Any, plan_path: str | Path, out: str | Path, options: FlyOptions = FlyOptions(), *,
                 overwrite: bool = False) -> PendingRun:
    """Hand the rounds of :func:`fly_rounds_on` to ``executor`` and return; :meth:`PendingRun.finish` writes the run.

    With an executor that can ``submit`` (:class:`~ndp_cli.execution.executor.TaskPool`) the rounds start now and
    fly while the caller does other work; with any other the rounds fly in :meth:`PendingRun.finish`.
    """
    from ndp_cli.execution import Task

    if not (options.sitl and options.lockstep and options.transport == "inprocess") or options.connect:
        raise InputDataError("rounds run as parallel tasks only in the in-process lockstep SITL "
                             "(--sitl --lockstep)", field="executor")
    plan = effective_plan(load_plan(plan_path), options)
    effects_entry = controller_model(options)[1].manifest()
    _, model_entry = predictor_for(plan, options)
    extra = {k: (str(v) if isinstance(v, Path) else list(v) if isinstance(v, tuple) else v) for k in TASK_FIELDS
             if (v := getattr(options, k)) is not None and v != getattr(FlyOptions(), k)}
    out = Path(out)
    owned = owned_inputs(plan_path, options)
    rounds = range(options.first_round, options.first_round + plan.rounds)
    stack = contextlib.ExitStack()
    tmp = stack.enter_context(atomic_dir(out, owned, stage=STAGE, overwrite=overwrite))
    try:
        work = tmp / "tasks"
        tasks = [Task(f"round_{r:02d}", "ndp_cli.fly.tasks:fly_run_round",
                      {"plan": str(Path(plan_path).resolve()), "controller": options.controller,
                       "model": str(options.model) if options.model else None, "round": r,
                       "seed": options.seed, **extra}, work / f"round_{r:02d}") for r in rounds]
        submitted = executor.submit(tasks) if hasattr(executor, "submit") else None
    except BaseException:
        stack.close()
        raise
    return PendingRun(executor, tasks, submitted, stack, tmp, out, owned, plan, options, model_entry, effects_entry,
                      overwrite)


class PendingRun:
    """The rounds of one run handed to an executor (:func:`start_rounds`), their staging folder held open."""

    def __init__(self, executor, tasks, submitted, stack, tmp, out, owned, plan, options, model_entry,
                 effects_entry, overwrite):
        self.executor, self.tasks, self.submitted, self.stack, self.tmp = executor, tasks, submitted, stack, tmp
        self.out, self.owned, self.plan, self.options = out, owned, plan, options
        self.model_entry, self.effects_entry, self.overwrite = model_entry, effects_entry, overwrite

    def abandon(self) -> None:
        """Give the run up: its staging folder goes, nothing is written at ``out``."""
        self.stack.__exit__(NdpError, NdpError("abandoned"), None)

    def finish(self, on_round: Callable[[int, dict[str, Any]], None] | None = None) -> FlyResult:
        """Wait for the rounds and write the run folder (``on_round(r, metrics)`` for each, in round order)."""
        try:
            written, manifest, summary, status, failures = self._assemble(on_round)
        except WroteBeside as beside:
            self.stack.__exit__(WroteBeside, beside, None)
            written, manifest, summary, status, failures = beside.args
        except BaseException as exc:
            self.stack.__exit__(type(exc), exc, exc.__traceback__)  # the staging folder goes; the error stands
            raise
        else:
            self.stack.close()
        return FlyResult(written, manifest, summary, False, status, tuple(failures))

    def _assemble(self, on_round):
        import json
        import shutil

        tmp, options, plan = self.tmp, self.options, self.plan
        rounds = [int(t.kwargs["round"]) for t in self.tasks]
        results = {res.key: res for res in (self.submitted.results() if self.submitted is not None
                                            else self.executor.run(self.tasks))}
        if all(res.status == "failed" for res in results.values()):
            raise NdpError(f"{len(results)} round(s) failed: "
                           + "; ".join(f"{k}: {res.error}" for k, res in results.items()), field="rounds")
        work = tmp / "tasks"
        round_metrics = []
        failures: list[str] = []
        for r in rounds:
            name = f"round_{r:02d}"
            if results[name].status == "failed":
                failures.append(f"round {r}: not flown: {results[name].error}")
                continue
            shutil.move(str(work / name / "rounds" / name), str(tmp / "rounds" / name))
            rm = json.loads((tmp / "rounds" / name / outputs.METRICS_NAME).read_text())
            rm["round"], rm["seed"] = r, options.seed + r - 1
            round_metrics.append(rm)
            failures += [f"round {r}: {reason}" for reason in rm.get("failure", [])]
            if on_round is not None:
                on_round(r, rm)
        shutil.rmtree(work)
        inputs = [plan.source] if plan.source and Path(plan.source).is_file() else []
        status = "failed" if failures else "complete"
        manifest, summary = write_run_files(tmp, plan, options, round_metrics, inputs, self.model_entry,
                                            "sitl-inprocess-lockstep-tasks", False, status, failures,
                                            self.effects_entry)
        if status != "complete" and not self.overwrite and is_complete_run(self.out):
            written = move_beside(tmp, self.out, self.owned)  # a failed run never replaces a complete one
            raise WroteBeside(written, manifest, summary, status, failures)
        return self.out, manifest, summary, status, failures
