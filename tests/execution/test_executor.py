import json
import os
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from ndp_cli.execution import LocalExecutor, RayExecutor, Task, make_executor
from ndp_cli.execution.executor import ExecutionError
from ndp_cli.execution.sweep import SweepSpec, load_sweep, run_sweep, summarize, t_interval_95
from ndp_cli.learn.schedules import FAST
from ndp_cli.learn.sweep import TrainOptions, options_to_dict
from ndp_cli.model.bundle import load_bundle

TRAIN = "ndp_cli.learn.tasks:train_bundle"


def _options(epochs=2):
    opts = TrainOptions(schedule=FAST.with_epochs(epochs).replace(max_wall_s=None), hidden=(8, 8),
                        lipschitz_pairs=500)
    return options_to_dict(opts)


def _tasks(labels, out, epochs=2, gammas=(0.0, 4.0), seeds=(0, 1)):
    return [
        Task(f"g{g:g}_s{s}", TRAIN, {"labels": str(labels), "gamma": g, "seed": s, "options": _options(epochs),
                                     "threads": 1}, out / f"g{g:g}_s{s}")
        for g in gammas for s in seeds
    ]


def _weights(folder):
    return np.concatenate([np.ravel(a) for w, b in load_bundle(folder).weights for a in (w, b)])


def test_local_pool_runs_tasks_and_a_rerun_skips_them(tiny_labels, tmp_path):
    tasks = _tasks(tiny_labels, tmp_path, gammas=(4.0,))
    first = LocalExecutor(workers=2).run(tasks)
    assert [r.status for r in first] == ["done", "done"]
    assert all(r.attempts == 1 for r in first)
    record = json.loads((tmp_path / "g4_s0" / "task.json").read_text())
    assert record["inputs_hash"] == tasks[0].inputs_hash
    assert load_bundle(tmp_path / "g4_s0").gamma == 4.0
    again = LocalExecutor(workers=2).run(tasks)
    assert [r.status for r in again] == ["skipped", "skipped"]
    assert again[0].value["test"]["mse"] == first[0].value["test"]["mse"]


def test_changed_inputs_are_not_skipped(tiny_labels, tmp_path):
    task = _tasks(tiny_labels, tmp_path, gammas=(4.0,), seeds=(0,))[0]
    LocalExecutor(workers=1).run([task])
    changed = Task(task.key, task.fn, {**task.kwargs, "seed": 5}, task.artifact_dir)
    assert changed.inputs_hash != task.inputs_hash
    assert LocalExecutor(workers=1).run([changed])[0].status == "done"


def test_a_failing_task_is_retried_then_recorded_without_stopping_the_others(tiny_labels, tmp_path):
    good = _tasks(tiny_labels, tmp_path, gammas=(4.0,), seeds=(0,))[0]
    bad = Task("bad", TRAIN, {**good.kwargs, "labels": str(tmp_path / "missing")}, tmp_path / "bad")
    results = LocalExecutor(workers=1, retries=2).run([bad, good])
    assert results[0].status == "failed" and results[0].attempts == 3
    assert "no such label table" in results[0].error
    assert results[1].status == "done"
    assert not (tmp_path / "bad").exists()


def test_a_task_pool_runs_what_was_submitted_beside_the_caller_in_the_tasks_order(tiny_labels, tmp_path):
    """Tasks submitted to an open pool fly while the caller works; their results are the local pool's, bit for bit,
    in the tasks' order; a failing task is tried again (in this process) and then recorded; a re-run skips."""
    from ndp_cli.execution import TaskPool

    tasks = _tasks(tiny_labels, tmp_path / "pool", gammas=(4.0,), seeds=(0, 1))
    bad = Task("bad", TRAIN, {**tasks[0].kwargs, "labels": str(tmp_path / "missing")}, tmp_path / "pool" / "bad")
    reference = LocalExecutor(workers=1).run(_tasks(tiny_labels, tmp_path / "seq", gammas=(4.0,), seeds=(0, 1)))
    with TaskPool(2, retries=1) as pool:
        submitted = pool.submit([tasks[1], bad, tasks[0]])
        assert all(not f.done() or f.result() for f in submitted.futures.values())  # submit does not wait
        results = submitted.results()
        again = pool.run(tasks)
    assert [r.key for r in results] == ["g4_s1", "bad", "g4_s0"]
    assert [r.status for r in results] == ["done", "failed", "done"] and results[1].attempts == 2
    assert "no such label table" in results[1].error
    for r, ref in ((results[2], reference[0]), (results[0], reference[1])):
        assert r.value["test"]["mse"] == ref.value["test"]["mse"]
    assert np.array_equal(_weights(tmp_path / "pool" / "g4_s0"), _weights(tmp_path / "seq" / "g4_s0"))
    assert [r.status for r in again] == ["skipped", "skipped"]
    with pytest.raises(ExecutionError, match="not open"):
        pool.submit(tasks)


def test_unknown_executor_and_missing_ray_say_what_to_do(monkeypatch):
    with pytest.raises(ExecutionError, match="expected 'local' or 'ray'"):
        make_executor("dask")
    import builtins

    real_import = builtins.__import__

    def no_ray(name, *args, **kwargs):
        if name == "ray":
            raise ImportError("No module named 'ray'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_ray)
    with pytest.raises(Exception, match=r"pip install -e '\.\[ray\]'"):
        RayExecutor()._init()


def test_t_interval_closed_form():
    mean, lo, hi = t_interval_95([1.0, 2.0, 3.0])
    # sd = 1, t(0.975, 2) = 4.302653, half = 4.302653 / sqrt(3)
    assert mean == 2.0 and hi - mean == pytest.approx(4.302653 / np.sqrt(3), rel=1e-6) and mean - lo == hi - mean


def test_summary_groups_over_seeds():
    spec = SweepSpec("s", "train", {}, {"gamma": [0.0, 4.0], "seed": [0, 1]})
    rows = [{"gamma": g, "seed": s, "key": "k", "status": "done", "attempts": 1, "wall_s": 1.0, "error": "",
             "worker": "", "test.mse": g + s} for g in (0.0, 4.0) for s in (0, 1)]
    groups = {g["gamma"]: g for g in summarize(spec, rows)}
    assert groups[4.0]["n"] == 2 and groups[4.0]["test.mse"]["mean"] == 4.5


def test_sweep_file_errors_name_the_field(tmp_path):
    bad = tmp_path / "g.toml"
    bad.write_text('[sweep]\nstage = "nope"\n')
    with pytest.raises(Exception, match="sweep.stage"):
        load_sweep(bad)
    bad.write_text('[sweep]\nstage = "train"\n[sweep.grid]\ngamma = []\n')
    with pytest.raises(Exception, match="sweep.grid.gamma"):
        load_sweep(bad)


def test_sweep_through_local_executor_writes_table_and_summary(tiny_labels, tmp_path):
    grid = tmp_path / "grid.toml"
    grid.write_text(
        f'[sweep]\nname = "t"\nstage = "train"\n[sweep.fixed]\nlabels = "{tiny_labels}"\nthreads = 1\n'
        f'[sweep.grid]\ngamma = [4.0]\nseed = [0, 1]\n'
    )
    spec = load_sweep(grid)
    spec = SweepSpec(spec.name, spec.stage, {**spec.fixed, "options": _options()}, spec.grid, spec.source)
    result = run_sweep(spec, tmp_path / "out", LocalExecutor(workers=1))
    assert result.failed == 0 and len(result.rows) == 2
    import pandas as pd

    table = pd.read_parquet(tmp_path / "out" / "results.parquet")
    assert list(table["seed"]) == [0, 1] and set(table["status"]) == {"done"}
    assert "test.mse" in table.columns
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["groups"][0]["n"] == 2 and "ci95_low" in summary["groups"][0]["test.mse"]
    assert (tmp_path / "out" / "results.csv").is_file()


def test_ray_results_identical_to_local_for_the_same_seeds(ray_local, tiny_labels, tmp_path):
    local = LocalExecutor(workers=1).run(_tasks(tiny_labels, tmp_path / "local"))
    remote = RayExecutor().run(_tasks(tiny_labels, tmp_path / "ray"))
    assert [r.status for r in remote] == ["done"] * 4
    assert len({r.worker for r in remote}) >= 1
    for a, b in zip(local, remote, strict=True):
        np.testing.assert_array_equal(_weights(tmp_path / "local" / a.key), _weights(tmp_path / "ray" / b.key))
        assert a.value["test"]["mse"] == b.value["test"]["mse"]


def _ray_task_pids():
    pids = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                cmd = (entry / "cmdline").read_bytes()
            except OSError:
                continue
            if cmd.startswith(b"ray::run_task"):
                pids.append(int(entry.name))
    return pids


def test_ray_sweep_survives_a_killed_worker(ray_local, tiny_labels, tmp_path):
    tasks = _tasks(tiny_labels, tmp_path, epochs=3000, gammas=(4.0,))
    results = {}
    runner = threading.Thread(target=lambda: results.setdefault("r", RayExecutor(retries=2).run(tasks)))
    runner.start()
    killed = None
    deadline = time.monotonic() + 60
    while killed is None and time.monotonic() < deadline and runner.is_alive():
        pids = _ray_task_pids()
        if pids:
            time.sleep(0.5)  # mid-run, not at start-up
            if pids[0] in _ray_task_pids():  # still running its task, not idle after finishing it
                os.kill(pids[0], signal.SIGKILL)
                killed = pids[0]
        time.sleep(0.05)
    runner.join(timeout=240)
    assert killed is not None, "no running task was found to kill"
    out = results["r"]
    assert [r.status for r in out] == ["done", "done"]
    assert max(r.attempts for r in out) == 2
