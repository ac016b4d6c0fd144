"""The γ sweep: train one bundle per γ (parallel processes where cores allow), then the table and figure.

Outputs in ``out``: ``gamma_<γ>/`` bundles (each written atomically by the
process that trained it, so a finished γ survives a later failure),
``metrics.json`` (the results table) and ``fz_maps.png`` (the Fig. 6 analogue).

Recommendation rule (a suggestion; the user picks γ): among the γ whose
out-of-support check passes, the lowest test MSE; on a tie the smaller γ. No
suggestion when none passes.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ndp_cli import __version__
from ndp_cli.artifacts import write_json_atomic
from ndp_cli.errors import NdpError
from ndp_cli.learn.dataset import FEATURE_UNITS, TARGET_UNITS, LabelData, load_labels
from ndp_cli.learn.figures import DEFAULT_HEIGHTS_M
from ndp_cli.learn.schedules import FAST, Schedule
from ndp_cli.learn.support import SupportOptions
from ndp_cli.tables import LABEL_FEATURES, LABEL_TARGETS

METRICS_JSON = "metrics.json"
FIGURE_PNG = "fz_maps.png"
SWEEP_SCHEMA_VERSION = 1
RECOMMENDATION_RULE = (
    "lowest test MSE among the γ whose out-of-support check passes (tie: smaller γ); a suggestion only"
)


@dataclasses.dataclass(frozen=True)
class TrainOptions:
    """Options of ``ndp train``. ``workers=None``: as many processes as γ values and cores allow."""

    gammas: tuple[float, ...] = (0.0, 2.0, 4.0, 8.0)
    schedule: Schedule = FAST
    hidden: tuple[int, ...] = (128, 64, 128)
    seed: int = 0
    workers: int | None = None
    device: str = "auto"
    heights_m: tuple[float, ...] = DEFAULT_HEIGHTS_M
    support: SupportOptions = SupportOptions()
    lipschitz_pairs: int = 20_000
    seeds: tuple[int, ...] = ()  # a γ x seed grid; empty: ``seed`` alone
    executor: str = "local"  # "local" (process pool) or "ray"
    ray_address: str | None = None
    retries: int = 0  # tries again after a failure (training failures are rarely transient)

    @property
    def seed_grid(self) -> tuple[int, ...]:
        return self.seeds or (self.seed,)


@dataclasses.dataclass(frozen=True)
class SweepResult:
    out: Path
    rows: list[dict[str, Any]]  # one per finished γ, in γ order
    failures: list[dict[str, Any]]  # {"gamma", "error"}
    recommendation: dict[str, Any]
    metrics_path: Path
    figure_path: Path | None


def bundle_name(gamma: float, seed: int | None = None) -> str:
    """``gamma_<γ>``, or ``gamma_<γ>_seed_<s>`` in a sweep over several seeds."""
    return f"gamma_{gamma:g}" if seed is None else f"gamma_{gamma:g}_seed_{seed}"


def recommend(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Apply :data:`RECOMMENDATION_RULE` to result rows."""
    passing = [r for r in rows if r["out_of_support"]["passed"]]
    if not passing:
        return {"rule": RECOMMENDATION_RULE, "gamma": None, "reason": "no γ passed the out-of-support check"}
    best = min(passing, key=lambda r: (r["test"]["mse"], r["gamma"]))
    return {
        "rule": RECOMMENDATION_RULE,
        "gamma": best["gamma"],
        "reason": f"test MSE {best['test']['mse']:.4g} N² with out-of-support max |F| "
        f"{best['out_of_support']['max_force_n']:.3g} N ≤ {best['out_of_support']['limit_n']:.3g} N",
    }


def _available_cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


def plan_workers(n_gammas: int, workers: int | None, device: str) -> tuple[int, int]:
    """``(processes, torch threads per process)``; a GPU run trains the γ one after another.

    On the CPU each process trains with one thread: the network is small, and more
    threads per step cost more in synchronization than they gain (several times slower
    per step on a loaded machine).
    """
    cores = _available_cores()
    if device == "cuda":
        return 1, max(1, cores)
    n = min(n_gammas, cores) if workers is None else max(1, min(workers, n_gammas))
    return n, 1


def _bundle_meta(data: LabelData, result: Any, row: dict[str, Any]) -> dict[str, Any]:
    return {
        "stage": "train",
        "tool": "ndp",
        "tool_version": __version__,
        "created_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "sizes": list(result.spec.sizes),
        "activation": "relu",
        "output_activation": "linear",
        "gamma": result.gamma,
        "spectral_normalization": "after every optimizer step W <- γ W / σ(W) where σ(W) > γ; biases untouched",
        "scaling": "none: the network maps raw inputs (m, m/s) to raw force (N)",
        "inputs": [{"name": n, "unit": u} for n, u in zip(LABEL_FEATURES, FEATURE_UNITS, strict=True)],
        "outputs": [{"name": n, "unit": u} for n, u in zip(LABEL_TARGETS, TARGET_UNITS, strict=True)],
        "frames": "inputs neighbour - ego, world ENU; outputs disturbance force on the ego, world ENU",
        "labels": {"path": str(data.path), "sha256": data.sha256},
        "seed": result.seed,
        "schedule": dataclasses.asdict(result.schedule),
        "metrics": row,
    }


def train_gamma(
    data: LabelData, gamma: float, options: TrainOptions, target: Path, threads: int | None = None
) -> dict:
    """Train γ with ``options.seed``, evaluate, and write the bundle folder ``target``; return its result row."""
    import torch

    from ndp_cli.learn.bundle import load_bundle, write_bundle
    from ndp_cli.learn.metrics import empirical_lipschitz, layer_sigmas, lipschitz_bound, mse_report
    from ndp_cli.learn.network import NetworkSpec
    from ndp_cli.learn.support import check_support
    from ndp_cli.learn.trainer import train_network

    if threads is not None:
        torch.set_num_threads(threads)
    t0 = time.perf_counter()
    spec = NetworkSpec(n_in=len(LABEL_FEATURES), hidden=tuple(options.hidden), n_out=len(LABEL_TARGETS))
    result = train_network(data, gamma, options.schedule, spec, seed=options.seed, device=options.device)
    from ndp_cli.learn.bundle import Bundle

    predictor = Bundle(target, result.weights, {"gamma": gamma})
    sigmas = layer_sigmas(result.weights)
    bound = lipschitz_bound(result.weights)
    support = check_support(predictor.predict, data.x_train, data.y_train, options.support)
    row = {
        "gamma": result.gamma,
        "seed": options.seed,
        "bundle": Path(target).name,
        "train": mse_report(data.y_train, predictor.predict(data.x_train)),
        "test": mse_report(data.y_test, predictor.predict(data.x_test)),
        "sigma": sigmas,
        "lipschitz_bound": bound,
        "gamma_bound": gamma ** len(sigmas) if gamma > 0 else None,
        "empirical_lipschitz": empirical_lipschitz(predictor.predict, data.x_train, options.lipschitz_pairs),
        "out_of_support": support.to_dict(),
        "train_wall_s": result.wall_s,
        "wall_s": time.perf_counter() - t0,
        "epochs_run": result.epochs_run,
        "best_epoch": result.best_epoch,
        "stopped_by": result.stopped_by,
        "device": result.device,
        "threads": torch.get_num_threads(),
        "split": {"n_fit": result.n_fit, "n_val": result.n_val, "n_test": data.n_test},
    }
    write_bundle(target, result.weights, _bundle_meta(data, result, row), state_dict=result.state_dict)
    load_bundle(target)  # what was written reads back
    return row


def run_sweep(
    labels: str | Path,
    out: str | Path,
    options: TrainOptions = TrainOptions(),
    on_done: Callable[[float, dict[str, Any] | None, str | None], None] | None = None,
) -> SweepResult:
    """Train every γ (x seed) of ``options`` on ``labels``; write bundles, ``metrics.json`` and the figure.

    Each (γ, seed) is one task on the executor ``options.executor``; a bundle
    already in ``out`` for the same labels and options is kept, not retrained.
    ``on_done(γ, row, error)`` is called as each task finishes.
    """
    from ndp_cli.execution import Task, make_executor
    from ndp_cli.learn.network import check_gamma
    from ndp_cli.learn.tasks import options_to_dict
    from ndp_cli.learn.trainer import resolve_device

    gammas = tuple(check_gamma(g) for g in options.gammas)
    if not gammas:
        raise NdpError("no γ given", field="gamma")
    if len(set(gammas)) != len(gammas):
        raise NdpError(f"γ values repeat: {list(gammas)}", field="gamma")
    seeds = options.seed_grid
    if len(set(seeds)) != len(seeds):
        raise NdpError(f"seeds repeat: {list(seeds)}", field="seed")
    data = load_labels(labels)
    device = resolve_device(options.device)
    options = dataclasses.replace(options, gammas=gammas, device=device)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    grid = [(g, s) for g in gammas for s in seeds]
    n_proc, threads = plan_workers(len(grid), options.workers, device)
    executor = make_executor(options.executor, workers=n_proc, ray_address=options.ray_address,
                             retries=options.retries)
    # How the tasks run does not change what they compute: keep it out of their inputs hash.
    plain = {k: v for k, v in options_to_dict(options).items()
             if k not in ("workers", "executor", "ray_address", "retries", "seeds")}
    tasks = {}
    for g, s in grid:
        name = bundle_name(g, None if len(seeds) == 1 else s)
        kwargs = {"labels": str(data.path), "gamma": g, "seed": s, "options": plain, "threads": threads}
        tasks[name] = (g, s, Task(name, "ndp_cli.learn.tasks:train_bundle", kwargs, out / name))
    rows: dict[tuple[float, int], dict] = {}
    failures: list[dict[str, Any]] = []

    def done(result: Any) -> None:
        g, s, _ = tasks[result.key]
        if result.status != "failed":
            rows[(g, s)] = dict(result.value)
        else:
            failures.append({"gamma": g, "error": result.error} | ({"seed": s} if len(seeds) > 1 else {}))
        if on_done is not None:
            on_done(g, rows.get((g, s)), result.error or None)

    t0 = time.perf_counter()
    executor.run([t for _, _, t in tasks.values()], progress=done)
    ordered = [rows[(g, s)] for g, s in grid if (g, s) in rows]
    recommendation = recommend(ordered)
    figure_path = None
    if ordered:
        from ndp_cli.learn.bundle import load_bundle
        from ndp_cli.learn.figures import write_fz_figure

        first_seed = [r for r in ordered if r.get("seed", seeds[0]) == seeds[0]]
        predictors = [(r["gamma"], load_bundle(out / r["bundle"]).predict) for r in first_seed]
        figure_path = write_fz_figure(out / FIGURE_PNG, predictors, data.x_train, options.heights_m)
    metrics = {
        "stage": "train",
        "schema_version": SWEEP_SCHEMA_VERSION,
        "tool_version": __version__,
        "created_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "labels": {"path": str(data.path), "sha256": data.sha256, "n_train": data.n_train, "n_test": data.n_test},
        "split": {
            "source": "the label table's 'split' column (train / test)",
            "validation": (
                f"every {options.schedule.val_every}th block of {options.schedule.val_block_rows} train rows "
                "(table order), held out for early stopping"
                if options.schedule.val_block_rows
                else "none"
            ),
        },
        "schedule": dataclasses.asdict(options.schedule),
        "network": {"sizes": [len(LABEL_FEATURES), *options.hidden, len(LABEL_TARGETS)], "activation": "relu"},
        "seeds": list(seeds),
        "device": device,
        "executor": options.executor,
        "processes": n_proc,
        "threads_per_process": threads,
        "sweep_wall_s": time.perf_counter() - t0,
        "results": ordered,
        "failures": failures,
        "recommendation": recommendation,
        "figure": None if figure_path is None else figure_path.name,
    }
    metrics_path = write_json_atomic(out / METRICS_JSON, metrics)
    return SweepResult(out, ordered, failures, recommendation, metrics_path, figure_path)
