"""Task functions of the training stage, run by :mod:`ndp_cli.execution` executors.

``train_bundle`` trains one (γ, seed) and writes its bundle into the folder the
executor hands it; ``ndp train`` and ``ndp sweep`` (stage ``train``) both use it.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from ndp_cli.execution.sweep import register_stage


def train_bundle(out_dir: Path, labels: str, gamma: float, seed: int = 0, options: dict | None = None,
                 threads: int | None = None, test_labels: str | list[str] | None = None) -> dict[str, Any]:
    """Train γ with ``seed`` on ``labels`` (tested on ``test_labels``, whole, when given); write the bundle into
    ``out_dir``; return its result row."""
    from ndp_cli.learn import sweep
    from ndp_cli.learn.dataset import load_labels

    opts = sweep.options_from_dict(options) if options else sweep.TrainOptions()
    opts = dataclasses.replace(opts, seed=int(seed))
    data = load_labels(labels, groups=opts.neighbours == "sum", test_paths=test_labels, inputs=opts.inputs)
    return sweep.train_gamma(data, float(gamma), opts, Path(out_dir), threads)


register_stage("train", "ndp_cli.learn.tasks:train_bundle")
