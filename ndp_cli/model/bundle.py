"""The model bundle: a folder per trained network, and loaders in numpy and CasADi.

Layout: ``model.npz`` (``W0, b0, W1, b1, …``; W out×in, float64, layer order),
``meta.json`` (layer sizes, activation, γ, input/output names and units, the
label data's hash, metrics) and ``model.pt`` (the torch state dict). The network
maps raw inputs (neighbour - ego position m and velocity m/s, world ENU) to the
raw disturbance force on the ego (N, world ENU): ReLU between layers, linear output. The inputs are one of
:data:`ndp_cli.tables.INPUT_SETS`, as the meta's ``inputs`` name them: the paper's six, or ``air``, those and the
ego's own velocity (m/s, world ENU); a bundle that names none is the paper's. A ``wake`` bundle (the meta's
``input_map``, :mod:`ndp_cli.model.wake`) takes the ``air`` nine and its network sees six features made of them:
:meth:`Bundle.network_features`; its envelope and training support are in those features.
:meth:`Bundle.features` builds a bundle's inputs from the relative state and the ego's velocity.
A bundle that states an ``envelope`` (:mod:`ndp_cli.model.envelope`: its training support, a fade
beyond it and a bound on |F|) answers within it, in :meth:`Bundle.predict` and :meth:`Bundle.casadi`
alike; :meth:`Bundle.predict_raw` is the bare network. Loading needs neither torch nor a GPU.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from ndp_cli.artifacts import atomic_path, json_text
from ndp_cli.errors import ArtifactError
from ndp_cli.model.envelope import Envelope, envelope_from_meta
from ndp_cli.model.wake import N_NETWORK_FEATURES, check_wake_speed, wake_features, wake_features_casadi
from ndp_cli.tables import INPUT_SETS, LABEL_FEATURES, LABEL_TARGETS, OWN_VELOCITY_INPUT_SETS

BUNDLE_SCHEMA_VERSION = 1
MODEL_NPZ = "model.npz"
META_JSON = "meta.json"
CHECKPOINT = "model.pt"
SUPPORTED_ACTIVATIONS = ("relu",)
# σ(W) ≤ γ holds to float32 rounding after the training's last exact projection: a larger σ is another network
GAMMA_TOLERANCE = 1e-3
# A neighbour's downwash is at most the momentum flux of its jet, its thrust: about its weight in hover (neighbours
# alike). No force a vehicle can reject is larger either: one weight sideways needs a 45 deg tilt, downwards
# twice the hover thrust. A network predicting more than this anywhere it will be asked is refused before arming.
MAX_FORCE_WEIGHT_FRACTION = 1.0
SUPPORT_GRID_POINTS = 4  # per relative feature over the training support's box: 4^6 = 4096 points
SUPPORT_GRID_POINTS_OWN = 3  # per own-velocity feature ("air" inputs): 4^6 3^3 = 110592 points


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

    def __init__(self, path: Path, weights: list[tuple[np.ndarray, np.ndarray]], meta: dict[str, Any],
                 envelope: Envelope | None = None):
        self.path = path
        self.weights = weights
        self.meta = meta
        self.envelope = envelope
        self._wt = [np.ascontiguousarray(w.T, dtype=np.float64) for w, _ in weights]
        self._b = [np.ascontiguousarray(b, dtype=np.float64) for _, b in weights]
        self._hidden = list(zip(self._wt[:-1], self._b[:-1], strict=True))
        self.wake_speed_mps = wake_speed(meta)  # None: the raw inputs are the network's

    @property
    def gamma(self) -> float:
        return float(self.meta["gamma"])

    @property
    def sizes(self) -> list[int]:
        return [self.weights[0][0].shape[1]] + [w.shape[0] for w, _ in self.weights]

    @property
    def input_names(self) -> tuple[str, ...]:
        return input_names(self.meta)

    @property
    def n_inputs(self) -> int:
        """The number of raw inputs :meth:`predict` takes: the network's own width ``sizes[0]``, or for a ``wake``
        bundle the nine its features are made of."""
        return self.sizes[0] if self.wake_speed_mps is None else len(self.input_names)

    @property
    def input_set(self) -> str:
        """The key of :data:`ndp_cli.tables.INPUT_SETS` whose columns are the inputs."""
        if self.wake_speed_mps is not None:
            return "wake"
        return next(k for k, v in INPUT_SETS.items() if v == self.input_names)

    @property
    def needs_own_velocity(self) -> bool:
        """Whether the raw inputs hold the ego's own velocity after the relative state."""
        return self.input_set in OWN_VELOCITY_INPUT_SETS

    def network_features(self, x: np.ndarray) -> np.ndarray:
        """The network's features (..., sizes[0]) from raw inputs ``x`` (..., n_inputs): themselves, or for a
        ``wake`` bundle :func:`ndp_cli.model.wake.wake_features`."""
        return x if self.wake_speed_mps is None else wake_features(x, self.wake_speed_mps)

    def features(self, relative: np.ndarray, own_velocity_mps: np.ndarray | None = None) -> np.ndarray:
        """The network's inputs (..., n_in) from the relative state ``relative`` (..., 6: neighbour - ego position m
        and velocity m/s, world ENU) and, for the ``air`` inputs, the ego's velocity (..., 3; m/s, world ENU)."""
        rel = np.asarray(relative, dtype=np.float64)
        if rel.shape[-1] != len(LABEL_FEATURES):
            raise ValueError(f"expected relative states (..., {len(LABEL_FEATURES)}), got shape {rel.shape}")
        n_own = self.n_inputs - len(LABEL_FEATURES)
        if n_own == 0:
            return rel
        if own_velocity_mps is None:
            raise ValueError(f"the bundle's inputs {list(self.input_names)} need the ego's velocity")
        own = np.broadcast_to(np.asarray(own_velocity_mps, dtype=np.float64), rel.shape[:-1] + (n_own,))
        return np.concatenate([rel, own], axis=-1)

    def predict(self, x: np.ndarray) -> np.ndarray:
        """Force (N) for inputs ``x`` of shape (..., n_in) (:attr:`input_names`), within the bundle's envelope;
        e.g. a (21, 6) horizon gives (21, 3)."""
        h = x if (type(x) is np.ndarray and x.dtype == np.float64) else np.asarray(x, dtype=np.float64)
        if h.shape[-1] != self.n_inputs:
            raise ValueError(f"{self.path}: expected inputs (..., {self.n_inputs}) ({', '.join(self.input_names)}), "
                             f"got shape {h.shape}")
        return self.predict_features(self.network_features(h))

    def predict_features(self, z: np.ndarray) -> np.ndarray:
        """Force (N) for the network's own features ``z`` (..., sizes[0]; :meth:`network_features`), within the
        envelope (stated in those features)."""
        f = self.predict_raw(z)
        return f if self.envelope is None else self.envelope.apply(z, f)

    def predict_raw(self, x: np.ndarray) -> np.ndarray:
        """The bare network's force (N) for its features ``x`` (..., sizes[0]), with no envelope."""
        h = x if (type(x) is np.ndarray and x.dtype == np.float64) else np.asarray(x, dtype=np.float64)
        for wt, b in self._hidden:
            h = h @ wt
            h += b
            np.maximum(h, 0.0, out=h)
        return h @ self._wt[-1] + self._b[-1]

    def casadi(self, x: Any) -> Any:
        """CasADi expression of the force for ``x`` of shape (n_in, n) (SX, MX or DM; the ``air`` inputs' own
        velocity is the NMPC's state), within the bundle's envelope as :meth:`predict`: a (3, n) expression."""
        import casadi as ca

        if x.shape[0] != self.n_inputs:
            raise ValueError(f"{self.path}: expected inputs ({self.n_inputs}, n), got {x.shape}")
        n_cols = x.shape[1]
        if self.wake_speed_mps is not None:
            x = wake_features_casadi(x, self.wake_speed_mps)
        h = x
        for i, (w, b) in enumerate(self.weights):
            h = ca.mtimes(ca.DM(w), h) + ca.repmat(ca.DM(b), 1, n_cols)
            if i < len(self.weights) - 1:
                h = ca.fmax(h, 0)
        return h if self.envelope is None else self.envelope.casadi(x, h)

    def casadi_function(self, name: str = "ndp_force", n_points: int = 1, symbolic: str = "SX") -> Any:
        """A ``casadi.Function`` from inputs (n_in, n_points) to force (3, n_points).

        ``symbolic="SX"`` expands every multiply (fast to evaluate, large for many
        points: map a one-point function instead); ``"MX"`` keeps matrix products.
        """
        import casadi as ca

        if symbolic not in ("SX", "MX"):
            raise ValueError(f"symbolic must be 'SX' or 'MX', got {symbolic!r}")
        x = getattr(ca, symbolic).sym("x", self.n_inputs, n_points)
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
    version or activation, arrays other than ``W0, b0, …``, shapes that do not chain, a network other
    than one of :data:`~ndp_cli.tables.INPUT_SETS` (the meta's ``inputs``; none: the paper's 6) to 3 force
    components, a non-finite weight or bias, a γ that is not a finite number
    >= 0 or that the weights do not satisfy (σ(W) <= γ in every layer when γ > 0), and ``sizes``,
    ``inputs`` or ``outputs`` in the meta that disagree with the weights.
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
    names = input_names(meta)
    if "inputs" in meta and names not in INPUT_SETS.values():
        sets = "; ".join(f"{k}: {list(v)}" for k, v in INPUT_SETS.items())
        raise ArtifactError(f"inputs {list(names)}; expected one of the input sets ({sets})", path=meta_path,
                            field="inputs")
    try:
        wake = wake_speed(meta)
    except ValueError as exc:
        raise ArtifactError(str(exc), path=meta_path, field="input_map") from exc
    if wake is not None and names != INPUT_SETS["wake"]:
        raise ArtifactError(f"a wake input map over inputs {list(names)}; expected {list(INPUT_SETS['wake'])}",
                            path=meta_path, field="inputs")
    width = N_NETWORK_FEATURES if wake is not None else len(names)
    if sizes[0] != width or sizes[-1] != len(LABEL_TARGETS):
        last = len(weights) - 1
        raise ArtifactError(
            f"the network maps {sizes[0]} inputs to {sizes[-1]} outputs; expected {width} features "
            f"({', '.join(names) if wake is None else 'the wake features of ' + ', '.join(names)}) to "
            f"{len(LABEL_TARGETS)} force components ({', '.join(LABEL_TARGETS)})",
            path=npz_path, field="W0" if sizes[0] != width else f"W{last}")
    if gamma > 0:
        # Trained on scaled inputs, γ bounds the first layer in those units: W0 diag(std) (the folded scaling)
        std = _input_std(meta, sizes[0], meta_path)
        sigmas = [float(np.linalg.norm(w * std if k == 0 and std is not None else w, 2))
                  for k, (w, _) in enumerate(weights)]
        worst = int(np.argmax(sigmas))
        if not sigmas[worst] <= gamma * (1.0 + GAMMA_TOLERANCE):
            raise ArtifactError(
                f"gamma {gamma:g} but the weights have sigma(W{worst}) = {sigmas[worst]:.6g}; a network trained with "
                "spectral normalization gamma has sigma(W) <= gamma in every layer (gamma 0: none)",
                path=meta_path, field="gamma")
    envelope = None
    if "envelope" in meta:
        envelope = envelope_from_meta(meta["envelope"], sizes[0])
        if isinstance(envelope, str):
            field, _, why = envelope.partition(": ")
            raise ArtifactError(why, path=meta_path, field=field)
    for key, width in (("inputs", len(names)), ("outputs", sizes[-1])):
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
    return Bundle(path, weights, meta, envelope)


def input_names(meta: dict[str, Any]) -> tuple[str, ...]:
    """The input columns a bundle's meta names (a malformed entry: None, refused by :func:`load_bundle`); none
    named: the paper's six."""
    cols = meta.get("inputs")
    if not isinstance(cols, list) or not cols:
        return LABEL_FEATURES
    return tuple(c.get("name") if isinstance(c, dict) else None for c in cols)


def wake_speed(meta: dict[str, Any]) -> float | None:
    """The wake speed (m/s) of a ``wake`` bundle's ``input_map`` (its ``wake_speed_mps``; null: inf, no shift), or
    None (no map: the raw inputs are the network's); ``ValueError`` for a map of another kind or a speed that is
    not finite and > 0."""
    spec = meta.get("input_map")
    if spec is None:
        return None
    if not isinstance(spec, dict) or spec.get("kind") != "wake":
        raise ValueError(f"input_map: expected {{\"kind\": \"wake\", \"wake_speed_mps\": ...}}, got {spec!r}")
    if spec.get("wake_speed_mps", 0) is None:
        return math.inf
    try:
        return check_wake_speed(spec.get("wake_speed_mps"))
    except ValueError as exc:
        raise ValueError(f"input_map.wake_speed_mps: {exc}") from None


def load_field_bundle(path: str | Path) -> Bundle:
    """A model bundle usable as the true downwash field (features neighbour - ego position and velocity, world
    ENU -> force on the ego, N); raises an :class:`~ndp_cli.errors.NdpError` naming the file and field."""
    bundle = load_bundle(path)
    inputs = [d.get("name") for d in bundle.meta.get("inputs", [])] or list(LABEL_FEATURES)
    outputs = [d.get("name") for d in bundle.meta.get("outputs", [])] or list(LABEL_TARGETS)
    if list(inputs) != list(LABEL_FEATURES) or list(outputs) != list(LABEL_TARGETS):
        raise ArtifactError(f"inputs {inputs} and outputs {outputs}; expected {list(LABEL_FEATURES)} -> "
                            f"{list(LABEL_TARGETS)}", path=path, field="inputs")
    return bundle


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


@dataclasses.dataclass(frozen=True)
class ForceCheck:
    """The largest force a bundle predicts where it will be asked, against the vehicle's weight."""

    max_force_n: float
    at_features: tuple[float, ...]  # where (the bundle's inputs: neighbour - ego position m, velocity m/s, …)
    where: str  # its training support, the box of the plan's relative states, or the plan's relative states
    limit_n: float
    n_points: int
    support_box: tuple[tuple[float, ...], tuple[float, ...]] | None  # (lo, hi), from the meta or the plan's states

    @property
    def passed(self) -> bool:
        return math.isfinite(self.max_force_n) and self.max_force_n <= self.limit_n

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self) | {"passed": self.passed}


def support_box(bundle: Bundle) -> tuple[np.ndarray, np.ndarray] | None:
    """The padded box of the training inputs that ``ndp train`` recorded (``metrics.out_of_support``), or None."""
    record = bundle.meta.get("metrics", {})
    record = record.get("out_of_support") if isinstance(record, dict) else None
    if not isinstance(record, dict) or "box_lo" not in record:
        return None
    width = bundle.sizes[0]
    box = []
    for key in ("box_lo", "box_hi"):
        value = record.get(key)
        if (not isinstance(value, list) or len(value) != width
                or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                           for v in value)):
            raise ArtifactError(f"expected {width} finite numbers (the training support's box), got {value!r}",
                                path=bundle.path / META_JSON, field=f"metrics.out_of_support.{key}")
        box.append(np.asarray(value, dtype=float))
    if np.any(box[1] < box[0]):
        raise ArtifactError("box_hi below box_lo; expected the training support's box", path=bundle.path / META_JSON,
                            field="metrics.out_of_support.box_hi")
    return box[0], box[1]


def check_forces(bundle: Bundle, weight_n: float, plan_features: np.ndarray | None = None,
                 fraction: float = MAX_FORCE_WEIGHT_FRACTION) -> ForceCheck:
    """The bundle's largest |F| over a grid of its training support's box and at ``plan_features`` (n, n_inputs; the
    raw inputs), both in the network's own features (where the support box and the ``at_features`` are).

    Without a recorded support the box is the one the plan's features span. Refused, an
    :class:`~ndp_cli.errors.ArtifactError` naming the bundle's ``model.npz``: a force that is not finite, or
    one above ``fraction`` of ``weight_n`` (the vehicle's weight).
    """
    width = bundle.sizes[0]  # the grid and the box are in the network's own features
    plan = np.zeros((0, bundle.n_inputs)) if plan_features is None else np.asarray(plan_features, float)
    if plan.ndim != 2 or plan.shape[1] != bundle.n_inputs:
        raise ValueError(f"expected the plan's inputs (n, {bundle.n_inputs}) for {bundle.path}, got shape "
                         f"{plan.shape}")
    plan = bundle.network_features(plan)
    recorded = support_box(bundle)
    box = recorded if recorded is not None or not len(plan) else (plan.min(axis=0), plan.max(axis=0))
    parts, names = [], []
    if box is not None:
        axes = [np.linspace(lo, hi, SUPPORT_GRID_POINTS if k < len(LABEL_FEATURES) else SUPPORT_GRID_POINTS_OWN)
                for k, (lo, hi) in enumerate(zip(*box, strict=True))]
        parts.append(np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, width))
        names.append("its training support" if recorded is not None else "the box of the plan's relative states")
    if len(plan):
        parts.append(plan)
        names.append("the plan's relative states")
    limit = fraction * weight_n
    box_entry = None if box is None else tuple(tuple(float(v) for v in edge) for edge in box)
    worst = ForceCheck(0.0, (), "", limit, 0, box_entry)
    n_points = 0
    for x, name in zip(parts, names, strict=True):
        with np.errstate(over="ignore", invalid="ignore"):
            force = np.linalg.norm(bundle.predict_features(x), axis=1)
        n_points += len(x)
        bad = ~np.isfinite(force)
        k = int(np.argmax(bad)) if bad.any() else int(np.argmax(force))
        value = math.inf if bad.any() else float(force[k])
        if not worst.at_features or value > worst.max_force_n:
            worst = dataclasses.replace(worst, max_force_n=value, at_features=tuple(float(v) for v in x[k]),
                                        where=name)
    worst = dataclasses.replace(worst, n_points=n_points)
    if not worst.passed:
        at = "[" + ", ".join(f"{v:.3g}" for v in worst.at_features) + "]"
        found = ("a non-finite force" if not math.isfinite(worst.max_force_n)
                 else f"|F| = {worst.max_force_n:.4g} N ({worst.max_force_n / weight_n:.3g} of the weight)")
        raise ArtifactError(f"predicts {found} at features {at} in {worst.where}; expected at most "
                            f"{fraction:g} of the vehicle's weight ({limit:.4g} N) wherever it will be asked",
                            path=bundle.path / MODEL_NPZ)
    return worst


def _input_std(meta: dict, n_in: int, meta_path: Path) -> np.ndarray | None:
    """The input scaling's std per feature folded into the first layer (meta ``scaling.std``), or None."""
    scaling = meta.get("scaling")
    if not isinstance(scaling, dict):
        return None
    std = np.asarray(scaling.get("std", []), dtype=float)
    if std.shape != (n_in,) or not np.all(np.isfinite(std) & (std > 0)):
        raise ArtifactError(f"scaling.std: expected {n_in} positive numbers (the folded input scaling)",
                            path=meta_path, field="scaling")
    return std
