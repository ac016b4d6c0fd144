"""The γ sweep: train one bundle per γ (parallel processes where cores allow), then the table and figure.

Outputs in ``out``, one artifact written as a whole (staged beside ``out`` and
swapped in, see :func:`ndp_cli.artifacts.atomic_dir`): ``gamma_<γ>/`` bundles,
``metrics.json`` (the results table, listing exactly those bundles),
``fz_maps.png`` (the Fig. 6 analogue) and ``manifest.json``. Finished bundles of
the earlier run for the same labels and options are carried over, not retrained.

Recommendation rule (a suggestion; the user picks γ): among the γ whose
out-of-support check passes, the lowest test MSE; on a tie the smaller γ. No
suggestion when none passes.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import json
import math
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from ndp_cli import __version__, numerics
from ndp_cli.artifacts import (
    ENVIRONMENT_KEY,
    MANIFEST_NAME,
    atomic_dir,
    check_output_dir,
    make_manifest,
    output_lock,
    write_json_atomic,
)
from ndp_cli.errors import NdpError
from ndp_cli.learn.dataset import (
    INPUT_UNITS,
    NEIGHBOURS,
    TARGET_UNITS,
    LabelData,
    gated_rows,
    load_labels,
    resolve_label_tables,
)
from ndp_cli.learn.figures import DEFAULT_HEIGHTS_M
from ndp_cli.learn.schedules import FAST, Schedule
from ndp_cli.learn.support import SupportOptions
from ndp_cli.model.wake import N_NETWORK_FEATURES, check_wake_speed, choose_wake_speed, wake_features
from ndp_cli.tables import INPUT_SETS, LABEL_FEATURES, LABEL_TARGETS, OWN_VELOCITY_INPUT_SETS

STAGE = "train"
WEIGHTINGS = ("none", "uncertainty")
INPUT_SCALINGS = ("none", "data")
# At these values (the training as it is without them) options stay out of the inputs hash: adding an option
# leaves the hash of a run that does not use it as it was
HASH_QUIET_DEFAULTS = {"neighbours": "pairs", "deterministic": False, "gate_height_m": None, "gate_radius_m": None,
                       "envelope": True, "weighting": "none", "input_scaling": "none", "inputs": "paper",
                       "wake_speed_mps": None}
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
    # An experiment plan: metrics.json reports how much of its relative states the labels cover
    # (:mod:`ndp_cli.plan.coverage`). It does not change what is trained.
    coverage_plan: str | None = None
    # "pairs": every label row a sample (the paper); "sum": every ego sample (a vehicle at one time, a row per
    # neighbour) a sample whose force is the network summed over its neighbours (campaigns of 3+ vehicles)
    neighbours: str = "pairs"
    # The bit-reproducible mode (:mod:`ndp_cli.numerics`): pinned kernels, one thread, on the CPU. The same
    # labels, options and seed then give the same model.npz on any x86-64 machine with the same libraries.
    deterministic: bool = False
    # The network's domain, as the NMPC's gating asks it: a neighbour above the ego by more than gate_height_m
    # (None: any) within gate_radius_m horizontally (None: any). A row outside it is not a sample of the pairwise
    # force (pairs: not trained on; sum: it adds nothing to its vehicle's force)
    gate_height_m: float | None = None
    gate_radius_m: float | None = None
    # The bundle's envelope (ndp_cli.model.envelope): its support, a fade beyond it and a bound on |F|
    envelope: bool = True
    # "uncertainty": minibatches draw each label in proportion to 1 / fd_sigma_n^2 (its stated uncertainty, the
    # label table's column), so noisy flights and samples weigh less; "none": every label alike
    weighting: str = "none"
    # "data": the network trains on each feature less the training rows' mean over their std, folded into the
    # exported first layer (ndp_cli.learn.network); "none": on the raw features
    input_scaling: str = "none"
    # The network's inputs (ndp_cli.tables.INPUT_SETS): "paper", neighbour - ego position and velocity; "air",
    # those and the ego's own velocity (world ENU), so the neighbour's velocity relative to still air is seen
    # "wake": the air columns, seen as the paper's six with the horizontal dp where the neighbour was when its wake
    # left it (ndp_cli.model.wake)
    inputs: str = "paper"
    # The "wake" inputs' sinking speed (m/s); None: chosen from the labels (ndp_cli.model.wake.choose_wake_speed)
    wake_speed_mps: float | None = None

    def __post_init__(self) -> None:
        if self.neighbours not in NEIGHBOURS:
            raise NdpError(f"expected one of {list(NEIGHBOURS)}, got {self.neighbours!r}", field="neighbours")
        if self.weighting not in WEIGHTINGS:
            raise NdpError(f"expected one of {list(WEIGHTINGS)}, got {self.weighting!r}", field="weighting")
        if self.inputs not in INPUT_SETS:
            raise NdpError(f"expected one of {list(INPUT_SETS)}, got {self.inputs!r}", field="inputs")
        if self.wake_speed_mps is not None:
            try:
                check_wake_speed(self.wake_speed_mps)
            except ValueError as exc:
                raise NdpError(str(exc), field="wake_speed_mps") from exc
            if self.inputs != "wake":
                raise NdpError(f"a wake speed is for the 'wake' inputs, not {self.inputs!r}", field="wake_speed_mps")
        if self.input_scaling not in INPUT_SCALINGS:
            raise NdpError(f"expected one of {list(INPUT_SCALINGS)}, got {self.input_scaling!r}",
                           field="input_scaling")

    @property
    def seed_grid(self) -> tuple[int, ...]:
        return self.seeds or (self.seed,)


def options_to_dict(options: TrainOptions) -> dict[str, Any]:
    """A :class:`TrainOptions` as plain JSON-serializable values."""
    return dataclasses.asdict(options)


def options_from_dict(data: dict[str, Any]) -> TrainOptions:
    """TrainOptions from plain values; keys left out (also inside ``schedule``, ``support``) keep their defaults."""
    base = TrainOptions()
    values = dict(data)
    if "schedule" in values:
        values["schedule"] = dataclasses.replace(base.schedule, **values["schedule"])
    if "support" in values:
        values["support"] = dataclasses.replace(base.support, **values["support"])
    for name in ("gammas", "hidden", "heights_m", "seeds"):
        if name in values:
            values[name] = tuple(values[name])
    return dataclasses.replace(base, **values)


@dataclasses.dataclass(frozen=True)
class SweepResult:
    out: Path
    rows: list[dict[str, Any]]  # one per finished γ, in γ order
    failures: list[dict[str, Any]]  # {"gamma", "error"}
    recommendation: dict[str, Any]
    metrics_path: Path
    figure_path: Path | None
    coverage: Any = None  # :class:`ndp_cli.plan.coverage.Coverage` when a coverage plan was given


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


def _bundle_meta(data: LabelData, result: Any, row: dict[str, Any], inputs: str = "paper",
                 input_map: dict[str, Any] | None = None) -> dict[str, Any]:
    return ({} if input_map is None else {"input_map": input_map}) | {
        "stage": "train",
        "tool": "ndp",
        "tool_version": __version__,
        "created_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "sizes": list(result.spec.sizes),
        "activation": "relu",
        "output_activation": "linear",
        "gamma": result.gamma,
        "spectral_normalization": "after every optimizer step W <- γ W / σ(W) where σ(W) > γ; biases untouched",
        "scaling": "none: the network maps raw inputs (m, m/s) to raw force (N)" if result.input_scaling is None
        else {"rule": "trained on (x - mean) / std per input, folded into the first layer: the exported network "
                      "maps raw inputs (m, m/s) to raw force (N)",
              "mean": list(result.input_scaling[0]), "std": list(result.input_scaling[1])},
        "inputs": [{"name": n, "unit": u} for n, u in zip(INPUT_SETS[inputs], INPUT_UNITS[inputs], strict=True)],
        "outputs": [{"name": n, "unit": u} for n, u in zip(LABEL_TARGETS, TARGET_UNITS, strict=True)],
        "frames": "inputs neighbour - ego, world ENU" + (" (vx_mps, vy_mps, vz_mps: the ego's own velocity)"
                                                        if inputs in OWN_VELOCITY_INPUT_SETS else "")
                  + "; outputs disturbance force on the ego, world ENU",
        "labels": {"path": str(data.path), "sha256": data.sha256},
        "seed": result.seed,
        "schedule": dataclasses.asdict(result.schedule),
        "metrics": row,
        ENVIRONMENT_KEY: numerics.numeric_environment(),  # of the process that trained it
    }


def train_gamma(
    data: LabelData, gamma: float, options: TrainOptions, target: Path, threads: int | None = None
) -> dict:
    """Train γ with ``options.seed``, evaluate, and write the bundle folder ``target``; return its result row."""
    import torch

    from ndp_cli.learn.metrics import empirical_lipschitz, layer_sigmas, lipschitz_bound, mse_report
    from ndp_cli.learn.network import NetworkSpec
    from ndp_cli.learn.support import check_support
    from ndp_cli.learn.trainer import resolve_device, train_network
    from ndp_cli.model.bundle import load_bundle, write_bundle

    # One thread on the CPU whatever the executor: the same float reductions, so the same weights bit for bit.
    torch.set_num_threads(threads if threads is not None and resolve_device(options.device) == "cuda" else 1)
    if options.deterministic or numerics.deterministic():  # the option, or NDP_DETERMINISTIC=1 in this process
        numerics.enable_deterministic()
        numerics.configure_torch()
    t0 = time.perf_counter()
    spec = NetworkSpec(n_in=network_width(options.inputs), hidden=tuple(options.hidden), n_out=len(LABEL_TARGETS))
    gate_train = gated_rows(data.x_train, options.gate_height_m, options.gate_radius_m)
    gate_test = gated_rows(data.x_test, options.gate_height_m, options.gate_radius_m)
    input_map = None
    if options.inputs == "wake":  # the network trains, and is scored and bounded, on its own six features
        input_map, data = wake_input_map(data, options, gate_train)
    if not gate_train.any():
        raise NdpError(f"no train row has its neighbour inside the gate (above by more than {options.gate_height_m} m "
                       f"within {options.gate_radius_m} m)", field="gate_height_m")
    weight = None
    if options.weighting == "uncertainty":
        if data.sigma_train is None:
            raise NdpError("weighting by uncertainty needs the labels' fd_sigma_n on every row (labels written by "
                           "this 'ndp label')", path=data.path, field="fd_sigma_n")
        weight = (float(np.median(data.sigma_train)) / data.sigma_train) ** 2
    result = train_network(data, gamma, options.schedule, spec, seed=options.seed, device=options.device,
                           neighbours=options.neighbours, row_mask=None if gate_train.all() else gate_train,
                           sample_weight=weight, scale_inputs=options.input_scaling == "data")
    from ndp_cli.learn.support import support_pad
    from ndp_cli.model.bundle import Bundle
    from ndp_cli.model.envelope import envelope_from_data

    support_options = options.support.for_labels(data.path)
    x_dom, y_dom = data.x_train[gate_train], data.y_train[gate_train]
    raw = Bundle(target, result.weights, {"gamma": gamma})
    envelope = None
    if options.envelope:
        lo, hi, pad, _ = support_pad(x_dom, support_options)
        envelope = envelope_from_data(x_dom, y_dom, lo - pad, hi + pad, pad)
    predictor = Bundle(target, result.weights, {"gamma": gamma}, envelope)
    if options.neighbours == "sum":  # the fit of the sum over each ego sample's neighbours
        from ndp_cli.learn.trainer import ego_samples, sum_over_neighbours

        fits = {part: mse_report(ego_samples(x, y, g)[2], sum_over_neighbours(predictor.predict, x, g, m))
                for part, x, y, g, m in (("train", data.x_train, data.y_train, data.group_train, gate_train),
                                         ("test", data.x_test, data.y_test, data.group_test, gate_test))}
    else:
        fits = {"train": mse_report(data.y_train[gate_train], predictor.predict(data.x_train[gate_train])),
                "test": mse_report(data.y_test[gate_test], predictor.predict(data.x_test[gate_test]))}
    sigmas = layer_sigmas(result.weights)
    bound = lipschitz_bound(result.weights)
    support = check_support(predictor.predict, x_dom, y_dom, support_options)
    raw_support = check_support(raw.predict, x_dom, y_dom, support_options) if envelope is not None else support
    row = {
        "gamma": result.gamma,
        "seed": options.seed,
        "bundle": Path(target).name,
        "train": fits["train"],
        "test": fits["test"],
        "sigma": sigmas,
        "lipschitz_bound": bound,
        # γ bounds each layer in the units the network trained in: raw units, or the scaled ones
        "gamma_bound": (gamma ** len(sigmas) / (1.0 if result.input_scaling is None else min(result.input_scaling[1]))
                        if gamma > 0 else None),
        "empirical_lipschitz": empirical_lipschitz(predictor.predict, data.x_train, options.lipschitz_pairs),
        "out_of_support": support.to_dict() | {
            "raw_max_force_n": raw_support.max_force_n, "raw_at_input": raw_support.at_input,
            "raw_passed": raw_support.passed,
            "bounded_by": "the bundle's envelope (support fade, |F| bound)" if envelope is not None else "none"},
        "envelope_max_force_n": None if envelope is None else envelope.max_force_n,
        "train_wall_s": result.wall_s,
        "wall_s": time.perf_counter() - t0,
        "epochs_run": result.epochs_run,
        "best_epoch": result.best_epoch,
        "stopped_by": result.stopped_by,
        "complete": result.complete,
        "steps_run": result.steps_run,
        "steps_planned": result.steps_planned,
        "device": result.device,
        "threads": torch.get_num_threads(),
        "split": {"n_fit": result.n_fit, "n_val": result.n_val, "n_test": data.n_test},
    }
    if not (gate_train.all() and gate_test.all()):
        row["split"]["gated"] = {"train": int(gate_train.sum()), "test": int(gate_test.sum())}
    if options.neighbours == "sum":
        row["neighbours"] = "sum"
        row["split"]["ego_samples"] = {"train": int(data.group_train.max()) + 1 if len(data.group_train) else 0,
                                       "test": int(data.group_test.max()) + 1 if len(data.group_test) else 0}
    meta = _bundle_meta(data, result, row, options.inputs, input_map)
    if envelope is not None:
        meta["envelope"] = envelope.to_dict()
    if options.gate_height_m is not None or options.gate_radius_m is not None:
        meta["gate"] = {"min_height_m": options.gate_height_m, "radius_m": options.gate_radius_m,
                        "rule": "trained on neighbours above the ego by more than min_height_m within radius_m "
                                "horizontally (null: any); elsewhere it is not a sample of the pairwise force"}
    if options.neighbours == "sum":
        meta["training_loss"] = ("MSE of the network summed over each ego sample's neighbours against its force "
                                 "(the network is the pairwise force)")
    write_bundle(target, result.weights, meta, state_dict=result.state_dict)
    load_bundle(target)  # what was written reads back
    return row


def network_width(inputs: str) -> int:
    """The network's own input width for the input set ``inputs`` (the ``wake`` set's six features of nine)."""
    return N_NETWORK_FEATURES if inputs == "wake" else len(INPUT_SETS[inputs])


def wake_input_map(data: LabelData, options: TrainOptions, gate_train: np.ndarray) -> tuple[dict[str, Any],
                                                                                          LabelData]:
    """The ``wake`` bundle's ``input_map`` (its speed: the option, else chosen from the gated train rows with the
    schedule's validation blocks held out) and ``data`` with its features as the network sees them."""
    from ndp_cli.learn.trainer import validation_mask

    if options.wake_speed_mps is not None:
        speed, scores, how = float(options.wake_speed_mps), None, "given"
    else:
        x, fz = data.x_train[gate_train], data.y_train[gate_train, 2]
        speed, scores = choose_wake_speed(x, fz, ~validation_mask(len(x), options.schedule))
        how = ("chosen from the labels: the least held-out F_z error of a nearest-neighbour regression in the "
               "interaction region (ndp_cli.model.wake.choose_wake_speed)")
    spec = {"kind": "wake", "wake_speed_mps": speed if math.isfinite(speed) else None, "how": how,
            "rule": "features: dp_xy - (max(dp_z, 0) / wake_speed_mps) (v_ego + dv)_xy, dp_z, dv (world ENU)"}
    if scores is not None:
        spec["heldout_fz_mse_n2"] = scores
    fitted = dataclasses.replace(data, x_train=wake_features(data.x_train, speed),
                                 x_test=wake_features(data.x_test, speed))
    return spec, fitted


def _complete_run(out: Path) -> bool:
    """True when ``out`` holds a train run in which every γ finished (a run not to be replaced by a failed one)."""
    try:
        metrics = json.loads((out / METRICS_JSON).read_text())
    except (OSError, ValueError):
        return False
    return isinstance(metrics, dict) and bool(metrics.get("results")) and not metrics.get("failures")


def _reuse_finished(tasks: list[Any], old: Path, staging: Path) -> None:
    """Bring finished bundles of the same inputs from the earlier run ``old`` into ``staging`` (hard links)."""
    import shutil

    from ndp_cli.execution.executor import TASK_RECORD, finished_record

    for task in tasks:
        src = old / task.artifact_dir.name
        if not (src / TASK_RECORD).is_file():
            continue
        if finished_record(dataclasses.replace(task, artifact_dir=src)) is None:
            continue
        try:
            shutil.copytree(src, task.artifact_dir, copy_function=os.link)
        except OSError:
            shutil.rmtree(task.artifact_dir, ignore_errors=True)
            shutil.copytree(src, task.artifact_dir)


def run_sweep(
    labels: str | Path | list[str | Path],
    out: str | Path,
    options: TrainOptions = TrainOptions(),
    on_done: Callable[[float, dict[str, Any] | None, str | None], None] | None = None,
    *,
    overwrite: bool = False,
    test_labels: str | Path | list[str | Path] | None = None,
) -> SweepResult:
    """Train every γ (x seed) of ``options`` on ``labels``; write bundles, ``metrics.json`` and the figure.

    ``test_labels``: label tables held out whole as the test set (leave flights out): every row of ``labels``
    then trains, every row of these tests.

    The run is one artifact: it is staged beside ``out`` and swapped in whole, so
    ``metrics.json`` always lists exactly the bundles beside it. A bundle of the
    earlier run in ``out`` for the same labels and options is kept, not retrained.
    A run in which every γ failed writes nothing; one in which some failed does
    not replace an earlier run where none did (its finished bundles are then lost).
    Each (γ, seed) is one task on the executor ``options.executor``;
    ``on_done(γ, row, error)`` is called as each task finishes. The run holds the lock of ``out``
    (:func:`ndp_cli.artifacts.output_lock`): a second run into it at the same time is refused.
    """
    with output_lock(out, STAGE):
        return _sweep(labels, out, options, on_done, overwrite=overwrite, test_labels=test_labels)


def _sweep(
    labels: str | Path | list[str | Path],
    out: str | Path,
    options: TrainOptions,
    on_done: Callable[[float, dict[str, Any] | None, str | None], None] | None,
    *,
    overwrite: bool,
    test_labels: str | Path | list[str | Path] | None = None,
) -> SweepResult:
    """:func:`run_sweep` under the output's lock."""
    from ndp_cli.execution import Task, make_executor
    from ndp_cli.learn.network import check_gamma
    from ndp_cli.learn.trainer import resolve_device

    gammas = tuple(check_gamma(g) for g in options.gammas)
    if not gammas:
        raise NdpError("no γ given", field="gamma")
    if len(set(gammas)) != len(gammas):
        raise NdpError(f"γ values repeat: {list(gammas)}", field="gamma")
    seeds = options.seed_grid
    if len(set(seeds)) != len(seeds):
        raise NdpError(f"seeds repeat: {list(seeds)}", field="seed")
    out = Path(out)
    given = list(labels) if isinstance(labels, (list, tuple)) else [labels]  # several label folders: their rows
    held_out = [] if test_labels is None else (
        list(test_labels) if isinstance(test_labels, (list, tuple)) else [test_labels])
    given = given + held_out
    check_output_dir(out, given, stage=STAGE, overwrite=overwrite)
    data = load_labels(labels, groups=options.neighbours == "sum", test_paths=held_out or None,
                       inputs=options.inputs)
    n_train_tables = len(data.paths) - (len(resolve_label_tables(held_out)) if held_out else 0)
    coverage = None if options.coverage_plan is None else label_coverage(data, options.coverage_plan)
    inputs = [*given, *data.paths]
    check_output_dir(out, inputs, stage=STAGE, overwrite=overwrite)
    deterministic = options.deterministic or numerics.deterministic()
    if deterministic:
        if options.device == "cuda":
            raise NdpError("the deterministic mode trains on the CPU (a GPU's kernels differ from machine to "
                           "machine); expected --device auto or cpu", field="device")
        numerics.enable_deterministic()
    device = "cpu" if deterministic else resolve_device(options.device)
    options = dataclasses.replace(options, gammas=gammas, device=device, deterministic=deterministic)
    grid = [(g, s) for g in gammas for s in seeds]
    n_proc, threads = plan_workers(len(grid), options.workers, device)
    # A process whose torch loaded before the deterministic mode was switched on trains in fresh processes.
    executor = make_executor(options.executor, workers=n_proc, ray_address=options.ray_address,
                             retries=options.retries, fresh_processes=deterministic and not numerics.torch_pinned())
    # How the tasks run, and which other (γ, seed) run beside them, does not change what each computes:
    # keep it out of their inputs hash (a task's own γ and seed are its arguments). Nor does the machine's
    # numeric environment, which the bundles record beside their results.
    plain = {k: v for k, v in options_to_dict(options).items()
             if k not in ("workers", "executor", "ray_address", "retries", "seeds", "gammas", "seed",
                          "coverage_plan") and not (k in HASH_QUIET_DEFAULTS and v == HASH_QUIET_DEFAULTS[k])}
    replace_complete = _complete_run(out)
    with atomic_dir(out, inputs, stage=STAGE, overwrite=overwrite) as staging:
        tasks = {}
        for g, s in grid:
            name = bundle_name(g, None if len(seeds) == 1 else s)
            train_tables = data.paths[:n_train_tables]
            tables = [str(p) for p in train_tables] if len(train_tables) > 1 else str(train_tables[0])
            kwargs = {"labels": tables, "gamma": g, "seed": s, "options": plain, "threads": threads}
            if held_out:
                kwargs["test_labels"] = [str(p) for p in data.paths[n_train_tables:]]
            tasks[name] = (g, s, Task(name, "ndp_cli.learn.tasks:train_bundle", kwargs, staging / name))
        _reuse_finished([t for _, _, t in tasks.values()], out, staging)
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
        if not ordered:
            failed = "; ".join(f"γ = {f['gamma']:g}: {f['error']}" for f in failures)
            raise NdpError(f"every γ failed ({failed}); nothing written, {out} is as it was")
        if failures and replace_complete:
            failed = "; ".join(f"γ = {f['gamma']:g}: {f['error']}" for f in failures)
            raise NdpError(f"{len(failures)} γ failed ({failed}); the complete earlier run in {out} is kept "
                           "and this run's bundles are not written")
        recommendation = recommend(ordered)
        from ndp_cli.learn.figures import write_fz_figure
        from ndp_cli.model.bundle import load_bundle

        first_seed = [r for r in ordered if r.get("seed", seeds[0]) == seeds[0]]
        bundles = [(r["gamma"], load_bundle(staging / r["bundle"])) for r in first_seed]
        # the maps are of the relative state; with the air inputs, of an ego at rest
        predictors = [(g, lambda x, b=b: b.predict(b.features(x, np.zeros(3)))) for g, b in bundles]
        write_fz_figure(staging / FIGURE_PNG, predictors, data.x_train[:, :len(LABEL_FEATURES)], options.heights_m,
                        y_train=data.y_train)
        metrics = _metrics(data, options, seeds, n_proc, threads, time.perf_counter() - t0, ordered, failures,
                           recommendation)
        if coverage is not None:
            metrics["coverage"] = coverage.to_dict() | {"plan": str(options.coverage_plan),
                                                         "summary": coverage.describe()}
        write_json_atomic(staging / METRICS_JSON, metrics)
        write_json_atomic(staging / MANIFEST_NAME, make_manifest(
            STAGE, SWEEP_SCHEMA_VERSION, inputs=[data.path],
            parameters=plain | {"gammas": list(gammas), "seeds": list(seeds)},
            metrics=METRICS_JSON, bundles=[r["bundle"] for r in ordered], complete=not failures,
        ))
    return SweepResult(out, ordered, failures, recommendation, out / METRICS_JSON, out / FIGURE_PNG, coverage)


def label_coverage(data: LabelData, plan_path: str | Path):
    """Coverage of ``plan_path``'s relative states by the train rows of ``data``."""
    from ndp_cli.plan.coverage import coverage
    from ndp_cli.plan.files import load_plan
    from ndp_cli.plan.states import plan_relative_states

    plan = load_plan(plan_path)
    return coverage(plan_relative_states(plan).features, data.x_train[:, :len(LABEL_FEATURES)],
                    gating_radius_m=plan.gating.horizontal_radius_m)


def _metrics(data: LabelData, options: TrainOptions, seeds: tuple[int, ...], n_proc: int, threads: int,
             wall_s: float, ordered: list[dict], failures: list[dict], recommendation: dict) -> dict[str, Any]:
    """The run's ``metrics.json``: the results table, with what produced it."""
    return {
        "stage": STAGE,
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
        "network": {"sizes": [network_width(options.inputs), *options.hidden, len(LABEL_TARGETS)],
                    "activation": "relu"},
        "seeds": list(seeds),
        "device": options.device,
        "executor": options.executor,
        "processes": n_proc,
        "threads_per_process": threads,
        "sweep_wall_s": wall_s,
        "results": ordered,
        "failures": failures,
        "complete": not failures and all(r.get("complete", True) for r in ordered),
        "incomplete": [r["bundle"] for r in ordered if r.get("complete") is False],
        "recommendation": recommendation,
        "figure": FIGURE_PNG,
    }
