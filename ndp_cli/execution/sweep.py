"""``ndp sweep``: expand a grid over a pipeline stage, run it on an executor, tabulate.

A grid file (TOML)::

    [sweep]
    name = "gamma_seeds"
    stage = "train"                 # a name in STAGES
    [sweep.fixed]                   # arguments every task gets
    labels = "runs/demo/labels"
    [sweep.grid]                    # the cartesian product of these
    gamma = [0.0, 1.0, 2.0, 4.0, 8.0]
    seed = [0, 1, 2, 3, 4]

A second stage can follow on every finished task of the first: under
``[sweep.then]`` (``stage``, ``input``, ``fixed``, ``grid``), ``input`` names the
argument that receives the upstream task's artifact folder (for example
``input = "model"`` to fly every trained bundle).

Each grid point is one task; its artifact goes to ``OUT/tasks/<key>``. The
results table (``results.parquet`` and ``results.csv``) has a row per task with
its grid values, status, attempts, wall time and the numbers the stage
returned; ``summary.json`` holds mean and 95 % interval of every number over
the replicate axes (``seed``, ``round``) for each remaining grid point.

Sweeps fly only the built-in SITL: a grid or fixed argument ``connect`` or
``arm`` (:data:`HARDWARE_KEYS`), in either stage, is refused when the file is read.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from ndp_cli.artifacts import check_output_dir, make_manifest, write_json_atomic, write_text_atomic
from ndp_cli.errors import InputDataError
from ndp_cli.execution.executor import Executor, ProgressCallback, Task, TaskResult
from ndp_cli.model.tomlio import read_toml

SWEEP_SCHEMA_VERSION = 1
REPLICATE_AXES = ("seed", "round")
HARDWARE_KEYS = ("connect", "arm")  # arguments that would fly real vehicles: never in a sweep
BOOKKEEPING = ("key", "status", "attempts", "wall_s", "error", "worker")  # columns every results row has

# Stage name -> "module:function" of a task function ``fn(out_dir, **kwargs) -> dict``.
STAGES: dict[str, str] = {}


def register_stage(name: str, fn_path: str) -> None:
    STAGES[name] = fn_path


@dataclasses.dataclass(frozen=True)
class SweepSpec:
    name: str
    stage: str
    fixed: Mapping[str, Any]
    grid: Mapping[str, Sequence[Any]]
    source: Path | None = None
    then: SweepSpec | None = None  # a stage run on each finished task of this one
    input: str = ""  # (for a ``then`` stage) the argument that receives the upstream artifact folder

    def points(self) -> list[dict[str, Any]]:
        axes = list(self.grid)
        return [dict(zip(axes, values, strict=True)) for values in itertools.product(*self.grid.values())]


def _point_key(point: Mapping[str, Any]) -> str:
    return "_".join(f"{k}-{v}" for k, v in point.items()) or "single"


def _parse_stage(path: Path, table: Mapping[str, Any], where: str, allowed: set[str]) -> dict[str, Any]:
    unknown = sorted(set(table) - allowed)
    if unknown:
        raise InputDataError(f"unknown key (allowed: {', '.join(sorted(allowed))})", path=path,
                             field=f"{where}.{unknown[0]}")
    stage = table.get("stage")
    if stage not in STAGES:
        raise InputDataError(f"unknown stage {stage!r}; expected one of {sorted(STAGES)}", path=path,
                             field=f"{where}.stage")
    grid = table.get("grid", {})
    for axis, values in grid.items():
        if not isinstance(values, list) or not values:
            raise InputDataError("expected a non-empty list", path=path, field=f"{where}.grid.{axis}")
    fixed = dict(table.get("fixed", {}))
    for part, keys in (("fixed", fixed), ("grid", grid)):
        hardware = sorted(set(keys) & set(HARDWARE_KEYS))
        if hardware:
            raise InputDataError("sweeps fly only the built-in SITL; fly external vehicles with 'ndp fly --connect'",
                                 path=path, field=f"{where}.{part}.{hardware[0]}")
    overlap = sorted(set(fixed) & set(grid))
    if overlap:
        raise InputDataError("is both fixed and a grid axis", path=path, field=f"{where}.grid.{overlap[0]}")
    for name, value in fixed.items():  # relative paths are relative to the grid file
        if isinstance(value, str) and not Path(value).is_absolute() and (path.parent / value).exists():
            fixed[name] = str((path.parent / value).resolve())
    return {"stage": stage, "fixed": fixed, "grid": dict(grid)}


def load_sweep(path: str | Path) -> SweepSpec:
    path = Path(path)
    data = read_toml(path, InputDataError)
    sweep = data.get("sweep")
    if not isinstance(sweep, Mapping):
        raise InputDataError("missing table [sweep]", path=path, field="sweep")
    _load_stage_registry()
    first = _parse_stage(path, sweep, "sweep", {"name", "stage", "fixed", "grid", "then"})
    then = None
    if "then" in sweep:
        table = sweep["then"]
        second = _parse_stage(path, table, "sweep.then", {"stage", "input", "fixed", "grid"})
        if not isinstance(table.get("input"), str) or not table["input"]:
            raise InputDataError("expected the argument name that receives each upstream artifact folder",
                                 path=path, field="sweep.then.input")
        then = SweepSpec(f"{sweep.get('name', path.stem)}.{second['stage']}", **second, source=path,
                         input=table["input"])
    return SweepSpec(str(sweep.get("name", path.stem)), **first, source=path, then=then)


def _load_stage_registry() -> None:
    # Stage modules register their task functions on import.
    import importlib

    for module in ("ndp_cli.learn.tasks", "ndp_cli.fly.tasks"):
        try:
            importlib.import_module(module)
        except ModuleNotFoundError as exc:
            if exc.name is None or not module.startswith(exc.name):
                raise


def tasks_for(spec: SweepSpec, out_dir: Path, upstream: Task | None = None) -> list[Task]:
    fn = STAGES[spec.stage]
    tasks = []
    for point in spec.points():
        key = _point_key(point)
        kwargs = {**spec.fixed, **point}
        if upstream is not None:
            key = f"{upstream.key}__{key}"
            kwargs[spec.input] = str(upstream.artifact_dir)
        tasks.append(Task(key=key, fn=fn, kwargs=kwargs, artifact_dir=out_dir / "tasks" / key))
    return tasks


def _flatten(prefix: str, value: Any, out: dict[str, Any]) -> None:
    if isinstance(value, Mapping):
        for k, v in value.items():
            _flatten(f"{prefix}.{k}" if prefix else str(k), v, out)
    elif isinstance(value, (int, float, str, bool)) or value is None:
        out[prefix] = value


def results_rows(spec: SweepSpec, results: Sequence[TaskResult],
                 points: Sequence[Mapping[str, Any]] | None = None) -> list[dict[str, Any]]:
    rows = []
    for point, result in zip(points if points is not None else spec.points(), results, strict=True):
        row: dict[str, Any] = dict(point)
        row.update(
            key=result.key,
            status=result.status,
            attempts=result.attempts,
            wall_s=result.wall_s,
            error=result.error,
            worker=result.worker,
        )
        _flatten("", dict(result.value), row)
        rows.append(row)
    return rows


def t_interval_95(values: Sequence[float]) -> tuple[float, float, float]:
    """Mean and two-sided 95 % Student-t interval; a single value gives a zero-width interval."""
    from scipy import stats

    n = len(values)
    mean = sum(values) / n
    if n < 2:
        return mean, mean, mean
    sd = math.sqrt(sum((v - mean) ** 2 for v in values) / (n - 1))
    half = stats.t.ppf(0.975, n - 1) * sd / math.sqrt(n)
    return mean, mean - half, mean + half


def summarize(spec: SweepSpec, rows: Sequence[Mapping[str, Any]],
              axes: Sequence[str] | None = None) -> list[dict[str, Any]]:
    axes = list(axes if axes is not None else spec.grid)
    group_axes = [a for a in axes if a not in REPLICATE_AXES]
    reserved = set(axes) | set(BOOKKEEPING)
    groups: dict[tuple, list[Mapping[str, Any]]] = {}
    for row in rows:
        if row["status"] != "failed":
            groups.setdefault(tuple(row[a] for a in group_axes), []).append(row)
    summary = []
    for values, members in groups.items():
        entry: dict[str, Any] = dict(zip(group_axes, values, strict=True))
        entry["n"] = len(members)
        numeric = sorted(
            {
                k
                for m in members
                for k, v in m.items()
                if k not in reserved and isinstance(v, (int, float)) and not isinstance(v, bool)
            }
        )
        for metric in numeric:
            vals = [float(m[metric]) for m in members if isinstance(m.get(metric), (int, float))]
            mean, lo, hi = t_interval_95(vals)
            entry[metric] = {"mean": mean, "ci95_low": lo, "ci95_high": hi, "n": len(vals)}
        summary.append(entry)
    return summary


@dataclasses.dataclass(frozen=True)
class SweepResult:
    out_dir: Path
    rows: list[dict[str, Any]]
    summary: list[dict[str, Any]]

    @property
    def failed(self) -> int:
        return sum(r["status"] == "failed" for r in self.rows)


def _write_table(out_dir: Path, stem: str, rows: Sequence[Mapping[str, Any]]) -> None:
    import pandas as pd

    from ndp_cli.artifacts import atomic_path

    table = pd.DataFrame(list(rows))
    with atomic_path(out_dir / f"{stem}.parquet") as tmp:
        table.to_parquet(tmp, index=False)
    write_text_atomic(out_dir / f"{stem}.csv", table.to_csv(index=False))


def _input_paths(spec: SweepSpec | None) -> list[Path]:
    """The grid file and every existing path named in its fixed values and grid (what the sweep reads)."""
    if spec is None:
        return []
    values = list(spec.fixed.values()) + [v for vs in spec.grid.values() for v in vs]
    named = [Path(v) for v in values if isinstance(v, str) and v and Path(v).exists()]
    return ([Path(spec.source)] if spec.source else []) + named + _input_paths(spec.then)


def run_sweep(spec: SweepSpec, out_dir: str | Path, executor: Executor,
              progress: ProgressCallback | None = None, *, overwrite: bool = False) -> SweepResult:
    """Run every grid point of ``spec`` (then its ``then`` stage) on ``executor``; write tables and summary.

    The results table (``results.parquet``/``.csv``) is the last stage's, its rows
    carrying the upstream grid values too; a two-stage sweep also writes the
    first stage's table as ``results_<stage>.parquet``/``.csv``. The folder is
    worked in place (finished tasks survive an interruption and are skipped on
    the next run); it must not hold an input, and one that ndp did not write is
    used only with ``overwrite`` (:func:`ndp_cli.artifacts.check_output_dir`).
    """
    out_dir = Path(out_dir)
    check_output_dir(out_dir, _input_paths(spec), stage="sweep", overwrite=overwrite)
    out_dir.mkdir(parents=True, exist_ok=True)
    if not (out_dir / "manifest.json").is_file():  # marks the folder as this sweep's while it runs
        write_json_atomic(out_dir / "manifest.json", make_manifest("sweep", SWEEP_SCHEMA_VERSION,
                                                                   parameters={"name": spec.name}, complete=False))
    first_tasks = tasks_for(spec, out_dir)
    results = executor.run(first_tasks, progress)
    rows = results_rows(spec, results)
    final_spec, axes = spec, list(spec.grid)
    if spec.then is not None:
        _write_table(out_dir, f"results_{spec.stage}", rows)
        then = spec.then
        tasks, points = [], []
        for up_task, up_row in zip(first_tasks, rows, strict=True):
            if up_row["status"] == "failed":
                continue
            for task, point in zip(tasks_for(then, out_dir, up_task), then.points(), strict=True):
                tasks.append(task)
                upstream_point = {(a if a not in point else f"{spec.stage}.{a}"): up_row[a] for a in spec.grid}
                points.append({**upstream_point, **point})
        rows = results_rows(then, executor.run(tasks, progress), points)
        final_spec = then
        axes = list(points[0]) if points else list(then.grid)
    _write_table(out_dir, "results", rows)
    summary = summarize(final_spec, rows, axes)
    write_json_atomic(out_dir / "summary.json", {"sweep": spec.name, "stage": final_spec.stage, "groups": summary})
    inputs = [spec.source] if spec.source else []
    write_json_atomic(out_dir / "manifest.json", make_manifest(
        "sweep", SWEEP_SCHEMA_VERSION, inputs=inputs,
        parameters={"name": spec.name, "stage": spec.stage, "fixed": dict(spec.fixed), "grid": dict(spec.grid),
                    "then": None if spec.then is None else {"stage": spec.then.stage, "input": spec.then.input,
                                                            "fixed": dict(spec.then.fixed),
                                                            "grid": dict(spec.then.grid)}},
        tasks=len(rows), failed=sum(r["status"] == "failed" for r in rows), complete=True,
    ))
    return SweepResult(out_dir, rows, summary)
