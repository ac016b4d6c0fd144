"""The γ sweep: train one bundle per γ (parallel processes where cores allow), then the table and figure.

Outputs in ``out``: ``gamma_<γ>/`` bundles (each written atomically by the
process that trained it, so a finished γ survives a later failure),
``metrics.json`` (the results table) and ``fz_maps.png`` (the Fig. 6 analogue).

Recommendation rule (a suggestion; the user picks γ): among the γ whose
out-of-support check passes, the lowest test MSE; on a tie the smaller γ. No
suggestion when none passes.
"""

from __future__ import annotations

import concurrent.futures as cf
import dataclasses
import datetime as _dt
import multiprocessing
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


@dataclasses.dataclass(frozen=True)
class SweepResult:
    out: Path
    rows: list[dict[str, Any]]  # one per finished γ, in γ order
    failures: list[dict[str, Any]]  # {"gamma", "error"}
    recommendation: dict[str, Any]
    metrics_path: Path
    figure_path: Path | None


def bundle_name(gamma: float) -> str:
    return f"gamma_{gamma:g}"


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
    """``(processes, torch threads per process)``; a GPU run trains the γ one after another."""
    cores = _available_cores()
    if device == "cuda":
        return 1, max(1, cores)
    n = min(n_gammas, cores) if workers is None else max(1, min(workers, n_gammas))
    return n, max(1, cores // n)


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


def train_gamma(data: LabelData, gamma: float, options: TrainOptions, out: Path, threads: int | None = None) -> dict:
    """Train, evaluate and write the bundle of one γ; return its result row."""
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

    predictor = Bundle(out, result.weights, {"gamma": gamma})
    sigmas = layer_sigmas(result.weights)
    bound = lipschitz_bound(result.weights)
    support = check_support(predictor.predict, data.x_train, data.y_train, options.support)
    row = {
        "gamma": result.gamma,
        "bundle": bundle_name(gamma),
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
    target = out / bundle_name(gamma)
    write_bundle(target, result.weights, _bundle_meta(data, result, row), state_dict=result.state_dict)
    load_bundle(target)  # what was written reads back
    return row


def _worker(labels_path: str, gamma: float, options: TrainOptions, out: str, threads: int) -> dict:
    data = load_labels(labels_path)
    return train_gamma(data, gamma, options, Path(out), threads)


def run_sweep(
    labels: str | Path,
    out: str | Path,
    options: TrainOptions = TrainOptions(),
    on_done: Callable[[float, dict[str, Any] | None, str | None], None] | None = None,
    trainer: Callable[..., dict] | None = None,
) -> SweepResult:
    """Train every γ of ``options`` on ``labels``; write bundles, ``metrics.json`` and the figure into ``out``.

    ``on_done(γ, row, error)`` is called as each γ finishes. ``trainer`` replaces
    :func:`train_gamma` (same signature) and forces in-process training.
    """
    from ndp_cli.learn.network import check_gamma
    from ndp_cli.learn.trainer import resolve_device

    gammas = tuple(check_gamma(g) for g in options.gammas)
    if not gammas:
        raise NdpError("no γ given", field="gamma")
    if len(set(gammas)) != len(gammas):
        raise NdpError(f"γ values repeat: {list(gammas)}", field="gamma")
    data = load_labels(labels)
    device = resolve_device(options.device)
    options = dataclasses.replace(options, gammas=gammas, device=device)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    n_proc, threads = plan_workers(len(gammas), options.workers, device)
    rows: dict[float, dict] = {}
    failures: list[dict[str, Any]] = []

    def done(gamma: float, row: dict | None, error: BaseException | None) -> None:
        if row is not None:
            rows[gamma] = row
        else:
            failures.append({"gamma": gamma, "error": str(error).splitlines()[0] if str(error) else repr(error)})
        if on_done is not None:
            on_done(gamma, row, None if error is None else failures[-1]["error"])

    t0 = time.perf_counter()
    if trainer is not None or n_proc == 1:
        fn = trainer or train_gamma
        for g in gammas:
            try:
                done(g, fn(data, g, options, out, threads), None)
            except NdpError as exc:
                done(g, None, exc)
            except (RuntimeError, ValueError, OSError, MemoryError) as exc:
                done(g, None, exc)
    else:
        ctx = multiprocessing.get_context("spawn")
        with cf.ProcessPoolExecutor(max_workers=n_proc, mp_context=ctx) as pool:
            futures = {pool.submit(_worker, str(data.path), g, options, str(out), threads): g for g in gammas}
            for fut in cf.as_completed(futures):
                try:
                    done(futures[fut], fut.result(), None)
                except Exception as exc:  # noqa: BLE001 - a worker's failure is recorded, the others go on
                    done(futures[fut], None, exc)
    ordered = [rows[g] for g in gammas if g in rows]
    recommendation = recommend(ordered)
    figure_path = None
    if ordered:
        from ndp_cli.learn.bundle import load_bundle
        from ndp_cli.learn.figures import write_fz_figure

        predictors = [(r["gamma"], load_bundle(out / r["bundle"]).predict) for r in ordered]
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
        "seed": options.seed,
        "device": device,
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
