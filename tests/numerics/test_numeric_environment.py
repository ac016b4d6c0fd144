import importlib.metadata
import json
import os
import platform
import subprocess
import sys

import numpy as np
import pytest
import torch

from ndp_cli import numerics
from ndp_cli.artifacts import ENVIRONMENT_KEY, make_manifest, sha256_file, write_json_atomic
from ndp_cli.execution import LocalExecutor, Task
from ndp_cli.learn.schedules import FAST
from ndp_cli.learn.sweep import TrainOptions, options_to_dict, run_sweep
from ndp_cli.learn.synthetic import SyntheticOptions, write_synthetic_labels


@pytest.fixture(scope="module")
def labels(tmp_path_factory):
    return write_synthetic_labels(tmp_path_factory.mktemp("labels"), SyntheticOptions(n_passes=6, rate_hz=20.0))


def test_every_manifest_records_the_numeric_environment():
    env = make_manifest("ingest", 1)[ENVIRONMENT_KEY]
    assert env["cpu"]["model"] and env["cpu"]["machine"] == platform.machine()
    assert env["python"]["version"] == platform.python_version() and env["os"]["system"] == platform.system()
    for name in numerics.LIBRARIES:
        assert env["libraries"][name] == importlib.metadata.version(name)
    # torch: the kernels it chose, its BLAS and LAPACK, its threads
    assert env["torch"]["cpu_capability"] == torch.backends.cpu.get_cpu_capability()
    assert env["torch"]["intra_op_threads"] == torch.get_num_threads()
    assert env["torch"]["interop_threads"] == torch.get_num_interop_threads()
    assert env["torch"]["deterministic_algorithms"] == torch.are_deterministic_algorithms_enabled()
    built = dict(kv.split("=", 1) for kv in torch.__config__.show().replace(",", " ").split() if "=" in kv)
    assert env["torch"]["blas"] == built["BLAS_INFO"] and env["torch"]["lapack"] == built["LAPACK_INFO"]
    # numpy: its BLAS and LAPACK as built, and the SIMD levels it found
    deps = np.show_config(mode="dicts")["Build Dependencies"]
    assert env["numpy"]["blas"]["name"] == deps["blas"]["name"] and env["numpy"]["lapack"]["version"] == deps[
        "lapack"]["version"]
    assert env["numpy"]["simd_baseline"] == np.show_config(mode="dicts")["SIMD Extensions"]["baseline"]
    assert set(env["environment"]) == {*numerics.THREAD_VARIABLES, *numerics.CODE_PATH_VARIABLES}
    assert env["environment"]["OMP_NUM_THREADS"] == os.environ.get("OMP_NUM_THREADS")
    assert env["deterministic"]["on"] is numerics.deterministic()
    json.dumps(env)  # JSON as it stands


def test_a_process_that_never_loaded_torch_records_it_as_not_loaded_and_does_not_import_it():
    """A fly or ingest process computes nothing with torch: its manifest says so, and writing it imports none."""
    code = ("import json, sys; from ndp_cli.artifacts import make_manifest, ENVIRONMENT_KEY; "
            "env = make_manifest('fly', 1)[ENVIRONMENT_KEY]; "
            "print(json.dumps([env['torch'], env['libraries']['torch'], 'torch' in sys.modules]))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    record, version, imported = json.loads(out.stdout)
    assert record == {"loaded": False} and not imported
    assert version == importlib.metadata.version("torch")  # the installed version is still named
    assert numerics.numeric_environment()["torch"]["loaded"] is True  # this process has torch


def test_the_loaded_openblas_is_named_with_the_kernels_it_chose():
    if "openblas" not in np.show_config(mode="dicts")["Build Dependencies"]["blas"]["name"]:
        pytest.skip("numpy is not built with OpenBLAS here")
    np.linalg.solve(np.eye(3), np.ones(3))  # loaded
    runtime = numerics.numeric_environment()["openblas_runtime"]
    assert runtime and all(entry["library"] for entry in runtime)
    # the core it runs: the one OPENBLAS_CORETYPE names when it is set (this process's value)
    cores = {entry.get("core") for entry in runtime}
    assert all(isinstance(c, str) and c for c in cores), runtime
    if os.environ.get("OPENBLAS_CORETYPE"):
        assert os.environ["OPENBLAS_CORETYPE"].lower() in {c.lower() for c in cores}, runtime
    assert all(entry["threads"] >= 1 for entry in runtime)


def test_the_environment_is_read_once_per_process(monkeypatch):
    first = numerics.numeric_environment()

    def no_more(*_):
        raise AssertionError("read again")

    monkeypatch.setattr(numerics, "_cpu_model", no_more)
    monkeypatch.setattr(numerics, "_torch_build", no_more)
    assert numerics.numeric_environment()["cpu"] == first["cpu"]


def _other_machine(doc):
    doc[ENVIRONMENT_KEY] = {"cpu": {"model": "another machine"}, "torch": {"cpu_capability": "AVX2"}}
    return doc


def test_a_folder_hash_leaves_the_environment_out(tmp_path):
    """Where a folder was written never changes its content hash (the one the sweep's skip logic uses)."""
    folder = tmp_path / "run"
    folder.mkdir()
    (folder / "table.bin").write_bytes(b"\x00\x01")
    manifest = make_manifest("ingest", 1, parameters={"a": 1})
    write_json_atomic(folder / "manifest.json", manifest)
    here = sha256_file(folder)
    write_json_atomic(folder / "manifest.json", _other_machine(dict(manifest)))
    assert sha256_file(folder) == here
    without = {k: v for k, v in manifest.items() if k != ENVIRONMENT_KEY}
    write_json_atomic(folder / "manifest.json", without)
    assert sha256_file(folder) == here  # as a manifest written before the environment was recorded
    write_json_atomic(folder / "manifest.json", without | {"parameters": {"a": 2}})
    assert sha256_file(folder) != here  # what it records still counts
    (folder / "manifest.json").write_text('{"stage": "ingest", not json')
    assert sha256_file(folder) != here  # an unreadable one: by its bytes


def test_a_sweep_task_over_a_folder_is_skipped_on_another_machine(tmp_path):
    labels = write_synthetic_labels(tmp_path / "labels", SyntheticOptions(n_passes=6, rate_hz=20.0))
    opts = options_to_dict(TrainOptions(schedule=FAST.with_epochs(2).replace(max_wall_s=None), hidden=(8, 8),
                                        lipschitz_pairs=500))
    task = Task("g4", "ndp_cli.learn.tasks:train_bundle",
                {"labels": str(labels), "gamma": 4.0, "seed": 0, "options": opts, "threads": 1}, tmp_path / "g4")
    assert LocalExecutor(workers=1).run([task])[0].status == "done"
    hash_here = task.inputs_hash
    manifest = json.loads((labels / "manifest.json").read_text())
    write_json_atomic(labels / "manifest.json", _other_machine(manifest))  # the labels came from elsewhere
    meta = json.loads((tmp_path / "g4" / "meta.json").read_text())
    assert meta[ENVIRONMENT_KEY]["torch"]["cpu_capability"] == torch.backends.cpu.get_cpu_capability()
    assert task.inputs_hash == hash_here
    assert LocalExecutor(workers=1).run([task])[0].status == "skipped"


def test_a_train_run_keeps_bundles_trained_elsewhere(labels, tmp_path):
    """The bundles record the environment they were trained in; another one never makes them retrain."""
    opts = TrainOptions(gammas=(4.0,), schedule=FAST.with_epochs(2).replace(max_wall_s=None), hidden=(8, 8),
                        lipschitz_pairs=500, workers=1)
    run_sweep(labels, tmp_path / "train", opts)
    meta_path = tmp_path / "train" / "gamma_4" / "meta.json"
    write_json_atomic(meta_path, _other_machine(json.loads(meta_path.read_text())))
    run_sweep(labels, tmp_path / "train", opts)
    assert json.loads(meta_path.read_text())[ENVIRONMENT_KEY]["cpu"]["model"] == "another machine"  # kept
    manifest = json.loads((tmp_path / "train" / "manifest.json").read_text())
    assert manifest[ENVIRONMENT_KEY]["cpu"]["model"] == numerics.numeric_environment()["cpu"]["model"]


def test_the_chain_and_a_sweeps_options_import_no_torch():
    """The chain's own process trains in workers: its stages' options, its bundles and its figures need no torch
    (importing it there held the campaign back by about 2 s)."""
    code = ("import sys; import ndp_cli.pipeline.chain; from ndp_cli.learn.sweep import TrainOptions; "
            "TrainOptions(neighbours='sum'); import ndp_cli.learn.figures, ndp_cli.model.bundle; "
            "print('torch' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
