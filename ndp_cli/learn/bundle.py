"""The model bundle: a folder per trained network, and loaders in numpy and CasADi.

Layout: ``model.npz`` (``W0, b0, W1, b1, …``; W out×in, float64, layer order),
``meta.json`` (layer sizes, activation, γ, input/output names and units, the
label data's hash, metrics) and ``model.pt`` (the torch state dict). The network
maps raw inputs (neighbour - ego position m and velocity m/s, world ENU) to the
raw disturbance force on the ego (N, world ENU): ReLU between layers, linear output.
Loading needs neither torch nor a GPU.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from ndp_cli.artifacts import atomic_path, json_text
from ndp_cli.errors import ArtifactError

BUNDLE_SCHEMA_VERSION = 1
MODEL_NPZ = "model.npz"
META_JSON = "meta.json"
CHECKPOINT = "model.pt"
SUPPORTED_ACTIVATIONS = ("relu",)


def mlp_forward(weights: list[tuple[np.ndarray, np.ndarray]], x: np.ndarray) -> np.ndarray:
    """Reference forward pass: ``x`` (..., n_in) to (..., n_out), ReLU between layers."""
    h = np.asarray(x, dtype=np.float64)
    for i, (w, b) in enumerate(weights):
        h = h @ w.T + b
        if i < len(weights) - 1:
            h = np.maximum(h, 0.0)
    return h


class Bundle:
    """A loaded network: :meth:`predict` in numpy, :meth:`casadi` as a CasADi expression."""

    def __init__(self, path: Path, weights: list[tuple[np.ndarray, np.ndarray]], meta: dict[str, Any]):
        self.path = path
        self.weights = weights
        self.meta = meta
        self._wt = [np.ascontiguousarray(w.T, dtype=np.float64) for w, _ in weights]
        self._b = [np.ascontiguousarray(b, dtype=np.float64) for _, b in weights]
        self._hidden = list(zip(self._wt[:-1], self._b[:-1], strict=True))

    @property
    def gamma(self) -> float:
        return float(self.meta["gamma"])

    @property
    def sizes(self) -> list[int]:
        return [self.weights[0][0].shape[1]] + [w.shape[0] for w, _ in self.weights]

    def predict(self, x: np.ndarray) -> np.ndarray:
        """Force (N) for features ``x`` of shape (..., 6); e.g. a (21, 6) horizon gives (21, 3)."""
        h = x if (type(x) is np.ndarray and x.dtype == np.float64) else np.asarray(x, dtype=np.float64)
        for wt, b in self._hidden:
            h = h @ wt
            h += b
            np.maximum(h, 0.0, out=h)
        return h @ self._wt[-1] + self._b[-1]

    def casadi(self, x: Any) -> Any:
        """CasADi expression of the force for ``x`` of shape (6, n) (SX, MX or DM): a (3, n) expression."""
        import casadi as ca

        n_cols = x.shape[1]
        h = x
        for i, (w, b) in enumerate(self.weights):
            h = ca.mtimes(ca.DM(w), h) + ca.repmat(ca.DM(b), 1, n_cols)
            if i < len(self.weights) - 1:
                h = ca.fmax(h, 0)
        return h

    def casadi_function(self, name: str = "ndp_force", n_points: int = 1, symbolic: str = "SX") -> Any:
        """A ``casadi.Function`` from features (6, n_points) to force (3, n_points).

        ``symbolic="SX"`` expands every multiply (fast to evaluate, large for many
        points: map a one-point function instead); ``"MX"`` keeps matrix products.
        """
        import casadi as ca

        if symbolic not in ("SX", "MX"):
            raise ValueError(f"symbolic must be 'SX' or 'MX', got {symbolic!r}")
        x = getattr(ca, symbolic).sym("x", self.sizes[0], n_points)
        return ca.Function(name, [x], [self.casadi(x)], ["features"], ["force_n"])


def write_bundle(
    target: str | Path,
    weights: list[tuple[np.ndarray, np.ndarray]],
    meta: dict[str, Any],
    state_dict: dict[str, Any] | None = None,
) -> Path:
    """Write the bundle folder ``target`` atomically (all three files appear together or not at all)."""
    target = Path(target)
    arrays = {}
    for i, (w, b) in enumerate(weights):
        arrays[f"W{i}"] = np.asarray(w, dtype=np.float64)
        arrays[f"b{i}"] = np.asarray(b, dtype=np.float64)
    meta = {"schema_version": BUNDLE_SCHEMA_VERSION, **meta}
    with atomic_path(target) as tmp:
        tmp.mkdir()
        np.savez(tmp / MODEL_NPZ, **arrays)
        (tmp / META_JSON).write_text(json_text(meta))
        if state_dict is not None:
            import torch

            torch.save(state_dict, tmp / CHECKPOINT)
    return target


def load_bundle(path: str | Path) -> Bundle:
    """Load a bundle folder; refuse anything a controller must not fly with.

    Refused, with an error naming the file and field: a missing or unreadable file, an unknown schema
    version or activation, arrays other than ``W0, b0, …``, shapes that do not chain, a non-finite
    weight or bias, a γ that is not a finite number >= 0, and ``sizes``, ``inputs`` or ``outputs`` in
    the meta that disagree with the weights.
    """
    path = Path(path)
    npz_path, meta_path = path / MODEL_NPZ, path / META_JSON
    for p in (npz_path, meta_path):
        if not p.is_file():
            raise ArtifactError(f"no {p.name}; expected a bundle folder written by 'ndp train'", path=path)
    try:
        meta = json.loads(meta_path.read_text())
    except json.JSONDecodeError as exc:
        raise ArtifactError(f"unreadable JSON ({exc.msg} at line {exc.lineno})", path=meta_path) from exc
    except (OSError, UnicodeDecodeError) as exc:
        raise ArtifactError(f"unreadable ({type(exc).__name__}); expected the meta.json of 'ndp train'",
                            path=meta_path) from exc
    if not isinstance(meta, dict):
        raise ArtifactError(f"a JSON {type(meta).__name__}; expected an object", path=meta_path)
    version = meta.get("schema_version")
    if version != BUNDLE_SCHEMA_VERSION:
        raise ArtifactError(
            f"schema version {version} is not supported (this ndp reads [{BUNDLE_SCHEMA_VERSION}])",
            path=meta_path,
            field="schema_version",
        )
    if meta.get("activation") not in SUPPORTED_ACTIVATIONS:
        raise ArtifactError(
            f"activation {meta.get('activation')!r}; expected one of {list(SUPPORTED_ACTIVATIONS)}",
            path=meta_path,
            field="activation",
        )
    gamma = meta.get("gamma")
    if isinstance(gamma, bool) or not isinstance(gamma, (int, float)) or not math.isfinite(gamma) or gamma < 0:
        raise ArtifactError(f"expected a finite number >= 0 (0: no spectral normalization), got {gamma!r}",
                            path=meta_path, field="gamma")
    weights = _read_weights(npz_path)
    sizes = [weights[0][0].shape[1]]
    for i, (w, b) in enumerate(weights):
        if w.ndim != 2 or w.shape[1] != sizes[-1] or b.shape != (w.shape[0],):
            raise ArtifactError(f"layer {i} shapes W{w.shape} b{b.shape} do not chain", path=npz_path, field=f"W{i}")
        sizes.append(w.shape[0])
    for i, (w, b) in enumerate(weights):
        for name, a in ((f"W{i}", w), (f"b{i}", b)):
            bad = int(np.size(a) - np.count_nonzero(np.isfinite(a)))
            if bad:
                raise ArtifactError(f"{bad} non-finite value(s) of {a.size}; expected finite weights "
                                    "(a diverged or damaged training run)", path=npz_path, field=name)
    if "sizes" in meta and (not isinstance(meta["sizes"], list) or list(meta["sizes"]) != sizes):
        raise ArtifactError(f"sizes {meta['sizes']} but the weights give {sizes}", path=meta_path, field="sizes")
    for key, width in (("inputs", sizes[0]), ("outputs", sizes[-1])):
        if key not in meta:
            continue
        cols = meta[key]
        if not isinstance(cols, list) or not all(isinstance(c, dict) and isinstance(c.get("name"), str)
                                                 for c in cols):
            raise ArtifactError("expected a list of {\"name\": ..., \"unit\": ...} entries", path=meta_path,
                                field=key)
        if len(cols) != width:
            raise ArtifactError(f"{len(cols)} column(s) but the network has {width} {key}", path=meta_path,
                                field=key)
    return Bundle(path, weights, meta)


def _read_weights(npz_path: Path) -> list[tuple[np.ndarray, np.ndarray]]:
    """``[(W0, b0), …]`` as float64 from ``model.npz``; an unreadable or odd file is an ArtifactError."""
    import zipfile

    try:
        with np.load(npz_path, allow_pickle=False) as npz:
            names = set(npz.files)
            n_layers = len([n for n in names if n.startswith("W")])
            expected = {f"W{i}" for i in range(n_layers)} | {f"b{i}" for i in range(n_layers)}
            if n_layers == 0 or names != expected:
                raise ArtifactError(f"arrays {sorted(names)}; expected W0, b0, … in layer order", path=npz_path)
            arrays = {n: npz[n] for n in sorted(names)}
    except ArtifactError:
        raise
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError) as exc:
        raise ArtifactError(f"unreadable ({type(exc).__name__}); expected the model.npz of 'ndp train'",
                            path=npz_path) from exc
    for name, a in arrays.items():
        if a.dtype.kind not in "fiu":
            raise ArtifactError(f"dtype {a.dtype}; expected numbers", path=npz_path, field=name)
    return [(arrays[f"W{i}"].astype(np.float64), arrays[f"b{i}"].astype(np.float64))
            for i in range(len(arrays) // 2)]
