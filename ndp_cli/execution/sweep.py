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

Each grid point is one task; its artifact goes to ``OUT/tasks/<key>``. The
results table (``results.parquet`` and ``results.csv``) has a row per task with
its grid values, status, attempts, wall time and the numbers the stage
returned; ``summary.json`` holds mean and 95 % interval of every number over
the replicate axes (``seed``, ``round``) for each remaining grid point.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from ndp_cli.artifacts import make_manifest, write_json_atomic, write_text_atomic
from ndp_cli.errors import InputDataError
from ndp_cli.execution.executor import Executor, ProgressCallback, Task, TaskResult
from ndp_cli.model.tomlio import read_toml

SWEEP_SCHEMA_VERSION = 1
REPLICATE_AXES = ("seed", "round")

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

    def points(self) -> list[dict[str, Any]]:
        axes = list(self.grid)
        return [dict(zip(axes, values, strict=True)) for values in itertools.product(*self.grid.values())]


def _point_key(point: Mapping[str, Any]) -> str:
    return "_".join(f"{k}-{v}" for k, v in point.items()) or "single"


def load_sweep(path: str | Path) -> SweepSpec:
    path = Path(path)
    data = read_toml(path, InputDataError)
    sweep = data.get("sweep")
    if not isinstance(sweep, Mapping):
        raise InputDataError("missing table [sweep]", path=path, field="sweep")
    unknown = sorted(set(sweep) - {"name", "stage", "fixed", "grid"})
    if unknown:
        raise InputDataError("unknown key (allowed: name, stage, fixed, grid)", path=path, field=f"sweep.{unknown[0]}")
    stage = sweep.get("stage")
    _load_stage_registry()
    if stage not in STAGES:
        raise InputDataError(
            f"unknown stage {stage!r}; expected one of {sorted(STAGES)}", path=path, field="sweep.stage"
        )
    grid = sweep.get("grid", {})
    for axis, values in grid.items():
        if not isinstance(values, list) or not values:
            raise InputDataError("expected a non-empty list", path=path, field=f"sweep.grid.{axis}")
    fixed = dict(sweep.get("fixed", {}))
    overlap = sorted(set(fixed) & set(grid))
    if overlap:
        raise InputDataError("is both fixed and a grid axis", path=path, field=f"sweep.grid.{overlap[0]}")
    for name, value in fixed.items():  # relative paths are relative to the grid file
        if isinstance(value, str) and (path.parent / value).exists() and not Path(value).is_absolute():
            fixed[name] = str((path.parent / value).resolve())
    return SweepSpec(str(sweep.get("name", path.stem)), stage, fixed, dict(grid), path)


def _load_stage_registry() -> None:
    # Stage modules register their task functions on import.
    import importlib

    for module in ("ndp_cli.learn.tasks", "ndp_cli.fly.tasks"):
        try:
            importlib.import_module(module)
        except ModuleNotFoundError as exc:
            if exc.name is None or not module.startswith(exc.name):
                raise


def tasks_for(spec: SweepSpec, out_dir: Path) -> list[Task]:
    fn = STAGES[spec.stage]
    tasks = []
    for point in spec.points():
        key = _point_key(point)
        tasks.append(Task(key=key, fn=fn, kwargs={**spec.fixed, **point}, artifact_dir=out_dir / "tasks" / key))
    return tasks


def _flatten(prefix: str, value: Any, out: dict[str, Any]) -> None:
    if isinstance(value, Mapping):
        for k, v in value.items():
            _flatten(f"{prefix}.{k}" if prefix else str(k), v, out)
    elif isinstance(value, (int, float, str, bool)) or value is None:
        out[prefix] = value


def results_rows(spec: SweepSpec, results: Sequence[TaskResult]) -> list[dict[str, Any]]:
    rows = []
    for point, result in zip(spec.points(), results, strict=True):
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


def summarize(spec: SweepSpec, rows: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    group_axes = [a for a in spec.grid if a not in REPLICATE_AXES]
    reserved = set(spec.grid) | {"key", "status", "attempts", "wall_s", "error", "worker"}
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


def run_sweep(
    spec: SweepSpec, out_dir: str | Path, executor: Executor, progress: ProgressCallback | None = None
) -> SweepResult:
    """Run every grid point of ``spec`` on ``executor`` and write the results table and summary."""
    import pandas as pd

    from ndp_cli.artifacts import atomic_path

    out_dir = Path(out_dir)
    results = executor.run(tasks_for(spec, out_dir), progress)
    rows = results_rows(spec, results)
    table = pd.DataFrame(rows)
    with atomic_path(out_dir / "results.parquet") as tmp:
        table.to_parquet(tmp, index=False)
    write_text_atomic(out_dir / "results.csv", table.to_csv(index=False))
    summary = summarize(spec, rows)
    write_json_atomic(out_dir / "summary.json", {"sweep": spec.name, "stage": spec.stage, "groups": summary})
    inputs = [spec.source] if spec.source else []
    write_json_atomic(
        out_dir / "manifest.json",
        make_manifest(
            "sweep",
            SWEEP_SCHEMA_VERSION,
            inputs=inputs,
            parameters={"name": spec.name, "stage": spec.stage, "fixed": dict(spec.fixed), "grid": dict(spec.grid)},
            tasks=len(rows),
            failed=sum(r["status"] == "failed" for r in rows),
        ),
    )
    return SweepResult(out_dir, rows, summary)
