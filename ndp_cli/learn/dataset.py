"""Reading and checking a label table for training.

A label table is the output of ``ndp label``: a folder with a parquet table
and ``manifest.json``, or the parquet file itself. Columns are
:data:`ndp_cli.tables.LABEL_COLUMNS`, optionally with those of
:data:`ndp_cli.tables.LABEL_OPTIONAL` (flight index, the ego's state); the
``split`` column says which rows are ``train`` and which ``test``. Features:
neighbour - ego position (m) and velocity (m/s), world ENU. Targets: disturbance
force on the ego (N), world ENU. With ``inputs="air"`` the features also hold the ego's own velocity
(m/s, world ENU; the label table's optional ``vx_mps, vy_mps, vz_mps``). Rows without a neighbour (``neighbor`` empty: a
vehicle that flew alone in a flight of the dataset) carry no features and are
left out; a table of single-vehicle labels (no pair features at all) is refused.

With ``groups`` (training on several neighbours at once, ``ndp train --neighbours sum``) every
row also carries the index of its *ego sample*: the rows of one vehicle at one time of one
flight (of one table), one row per neighbour, whose force is the sum of the pairwise forces.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from ndp_cli.artifacts import MANIFEST_NAME, read_manifest, sha256_file
from ndp_cli.errors import InputDataError
from ndp_cli.tables import (
    INPUT_SETS,
    LABEL_COLUMNS,
    LABEL_FEATURES,
    LABEL_OPTIONAL,
    LABEL_SINGLE_COLUMNS,
    LABEL_TABLE_SCHEMA_VERSION,
    LABEL_TARGETS,
)

# How the loss meets a vehicle's neighbours (ndp_cli.learn.trainer): "pairs", the paper's, every label row a sample;
# "sum", every ego sample (a row per neighbour) one, the network summed over its rows against its force
NEIGHBOURS = ("pairs", "sum")
LABEL_TABLE_NAMES = ("labels.parquet",)  # preferred names inside a label folder
MIN_TRAIN_ROWS = 100
MIN_TEST_ROWS = 20
SPLIT_VALUES = ("train", "test")

FEATURE_UNITS = ("m", "m", "m", "m/s", "m/s", "m/s")
# per input set (tables.INPUT_SETS)
INPUT_UNITS = {"paper": FEATURE_UNITS, "air": FEATURE_UNITS + ("m/s",) * 3, "wake": FEATURE_UNITS + ("m/s",) * 3}
SIGMA_COLUMN = "fd_sigma_n"
TARGET_UNITS = ("N", "N", "N")


@dataclasses.dataclass(frozen=True)
class LabelData:
    """Training and test arrays from one label table (float64; rows in table order)."""

    path: Path  # the parquet file read (the first, when several were)
    sha256: str  # hash of that file's bytes (several files: of their hashes, in order)
    x_train: np.ndarray  # (n_train, 6) features (9 with the "air" and "wake" inputs)
    y_train: np.ndarray  # (n_train, 3) force, N
    x_test: np.ndarray
    y_test: np.ndarray

    paths: tuple[Path, ...] = ()  # every parquet file read, in order
    # With groups: the ego sample (table, flight, vehicle, t_s) of each row, numbered in order of first appearance
    group_train: np.ndarray | None = None
    group_test: np.ndarray | None = None
    # The label uncertainty per row (N, 1 sigma; the label table's fd_sigma_n), where every table has it
    sigma_train: np.ndarray | None = None
    sigma_test: np.ndarray | None = None

    @property
    def n_train(self) -> int:
        return len(self.x_train)

    @property
    def n_test(self) -> int:
        return len(self.x_test)


def gated_rows(x: np.ndarray, height_m: float | None, radius_m: float | None) -> np.ndarray:
    """Rows (n,) whose neighbour is above the ego by more than ``height_m`` within ``radius_m`` horizontally
    (features: neighbour - ego position m first; None: no bound)."""
    x = np.asarray(x, dtype=float)
    keep = np.ones(len(x), dtype=bool)
    if height_m is not None:
        keep &= x[:, 2] > height_m
    if radius_m is not None:
        keep &= np.hypot(x[:, 0], x[:, 1]) <= radius_m
    return keep


def resolve_label_table(path: str | Path) -> Path:
    """The parquet file of a label folder, or ``path`` itself.

    In a folder: the table its ``manifest.json`` names (checked to be the label
    stage's, of a known schema version), else ``labels.parquet``, else the only ``*.parquet``.
    """
    path = Path(path)
    if not path.exists():
        raise InputDataError("no such label table or folder", path=path)
    if path.is_file():
        if path.suffix != ".parquet":
            raise InputDataError("expected a parquet label table or the output folder of 'ndp label'", path=path)
        return path
    if (path / MANIFEST_NAME).is_file():
        manifest = read_manifest(path, "label", (LABEL_TABLE_SCHEMA_VERSION,))
        name = manifest.get("table")
        if isinstance(name, str):
            if not (path / name).is_file():
                raise InputDataError(f"the manifest names table '{name}', which is missing", path=path, field="table")
            return path / name
    for name in LABEL_TABLE_NAMES:
        if (path / name).is_file():
            return path / name
    found = sorted(path.glob("*.parquet"))
    if len(found) == 1:
        return found[0]
    if not found:
        raise InputDataError("no parquet label table in this folder; expected the output of 'ndp label'", path=path)
    names = ", ".join(p.name for p in found)
    raise InputDataError(f"several parquet tables ({names}); pass the label table file itself", path=path)


def resolve_label_tables(paths: str | Path | Sequence[str | Path]) -> list[Path]:
    """The label tables ``paths`` name: files, label folders, or folders of label folders (in name order)."""
    items = [paths] if isinstance(paths, (str, Path)) else list(paths)
    if not items:
        raise InputDataError("no label table given")
    out = []
    for raw in items:
        path = Path(raw)
        if path.is_dir() and not (path / MANIFEST_NAME).is_file() and not list(path.glob("*.parquet")):
            subs = sorted(p for p in path.iterdir() if p.is_dir() and (p / MANIFEST_NAME).is_file())
            if subs:
                out.extend(resolve_label_table(p) for p in subs)
                continue
        out.append(resolve_label_table(path))
    return out


def load_labels(
    path: str | Path | Sequence[str | Path], *, min_train_rows: int = MIN_TRAIN_ROWS,
    min_test_rows: int = MIN_TEST_ROWS, groups: bool = False,
    test_paths: str | Path | Sequence[str | Path] | None = None, inputs: str = "paper",
) -> LabelData:
    """Read and check one or more label tables (their rows together); raise :class:`InputDataError` naming
    the file and field on bad input. ``groups``: number the rows' ego samples too (see the module).
    ``test_paths``: other label tables that are the test set, whole (leave flights out); every row of
    ``path``'s tables is then a train row, whatever its split. ``inputs``: the input set
    (:data:`ndp_cli.tables.INPUT_SETS`) the features hold."""
    import hashlib

    if inputs not in INPUT_SETS:
        raise InputDataError(f"expected one of {list(INPUT_SETS)}, got {inputs!r}", field="inputs")
    features = INPUT_SETS[inputs]

    table_paths = resolve_label_tables(path)
    tables = [_read_checked(p, features) for p in table_paths]
    if test_paths is not None:
        held_out = resolve_label_tables(test_paths)
        both = set(map(str, table_paths)) & set(map(str, held_out))
        if both:
            raise InputDataError("a label table is both trained on and held out for testing", path=sorted(both)[0],
                                 field="split")
        tables = [t.assign(split="train") for t in tables] + [_read_checked(p, features).assign(split="test")
                                                                 for p in held_out]
        table_paths = table_paths + held_out
    if groups:
        tables = [t.assign(_table=k) for k, t in enumerate(tables)]
    table = pd.concat(tables, ignore_index=True) if len(tables) > 1 else tables[0]
    table_path = table_paths[0]
    where = table_path if len(table_paths) == 1 else Path(", ".join(str(p) for p in table_paths))
    split = table["split"].astype(str)
    is_train = (split == "train").to_numpy()
    is_test = (split == "test").to_numpy()
    if is_train.sum() < min_train_rows:
        raise InputDataError(
            f"{int(is_train.sum())} train rows; need at least {min_train_rows}", path=where, field="split"
        )
    if is_test.sum() < min_test_rows:
        raise InputDataError(
            f"{int(is_test.sum())} test rows; need at least {min_test_rows}", path=where, field="split"
        )
    x = table[list(features)].to_numpy(dtype=np.float64)
    y = table[list(LABEL_TARGETS)].to_numpy(dtype=np.float64)
    hashes = [sha256_file(p) for p in table_paths]
    digest = hashes[0] if len(hashes) == 1 else hashlib.sha256("".join(hashes).encode()).hexdigest()
    group = _ego_samples(table, y, where) if groups else None
    sigma = None
    if SIGMA_COLUMN in table.columns:
        sigma = pd.to_numeric(table[SIGMA_COLUMN], errors="coerce").to_numpy(dtype=float)
        if not np.all(np.isfinite(sigma) & (sigma > 0)):
            sigma = None  # a table without a stated uncertainty for every row: none is used
    return LabelData(
        path=table_path,
        sha256=digest,
        x_train=x[is_train],
        y_train=y[is_train],
        x_test=x[is_test],
        y_test=y[is_test],
        paths=tuple(table_paths),
        group_train=None if group is None else _renumber(group[is_train]),
        group_test=None if group is None else _renumber(group[is_test]),
        sigma_train=None if sigma is None else sigma[is_train],
        sigma_test=None if sigma is None else sigma[is_test],
    )


def _ego_samples(table: pd.DataFrame, y: np.ndarray, where: Path) -> np.ndarray:
    """The ego sample of each row (table, flight, vehicle, t_s); its rows must share one force and split."""
    keys = ["_table", "flight", "vehicle", "t_s"] if "flight" in table.columns else ["_table", "vehicle", "t_s"]
    group = table.groupby(keys, sort=False).ngroup().to_numpy()
    order = np.argsort(group, kind="stable")
    g, yy = group[order], y[order]
    same = g[1:] == g[:-1]
    spread = np.abs(yy[1:] - yy[:-1]).max(axis=1)[same] if same.any() else np.zeros(0)
    if spread.size and spread.max() > 1e-6:
        raise InputDataError("rows of one vehicle at one time carry different forces; expected one force per ego "
                             "sample (the label stage's table)", path=where, field=LABEL_TARGETS[0])
    split = table["split"].astype(str).to_numpy()[order]
    if np.any(split[1:][same] != split[:-1][same]):
        raise InputDataError("rows of one vehicle at one time are in different splits", path=where, field="split")
    return group


def _renumber(group: np.ndarray) -> np.ndarray:
    """Group ids 0, 1, ... in order of first appearance."""
    _, first, inverse = np.unique(group, return_index=True, return_inverse=True)
    rank = np.empty(len(first), dtype=np.int64)
    rank[np.argsort(first, kind="stable")] = np.arange(len(first))
    return rank[inverse]


def _read_checked(table_path: Path, features: tuple[str, ...] = LABEL_FEATURES) -> pd.DataFrame:
    """One label table's rows with a neighbour, checked (columns, finite values of ``features`` and the targets,
    split names)."""
    try:
        table = pd.read_parquet(table_path)
    except Exception as exc:  # noqa: BLE001 - pyarrow raises several types for unreadable files
        raise InputDataError(f"unreadable parquet ({type(exc).__name__})", path=table_path) from exc
    columns = list(table.columns)
    if not any(c in columns for c in LABEL_FEATURES) and all(c in columns for c in LABEL_SINGLE_COLUMNS):
        raise InputDataError(
            "single-vehicle labels (no neighbour in any flight, so no pair features): 'ndp train' fits the force "
            "a neighbour causes and needs labels of two or more vehicles flying together",
            path=table_path,
            field=LABEL_FEATURES[0],
        )
    missing = [c for c in LABEL_COLUMNS if c not in columns]
    if missing:
        raise InputDataError(
            f"missing column(s) {', '.join(missing)}; a label table has {', '.join(LABEL_COLUMNS)}",
            path=table_path,
            field=missing[0],
        )
    extra = [c for c in columns if c not in LABEL_COLUMNS + LABEL_OPTIONAL]
    if extra:
        raise InputDataError(
            f"unexpected column(s) {', '.join(extra)}; a label table has {', '.join(LABEL_COLUMNS)} "
            f"(and optionally {', '.join(LABEL_OPTIONAL)})",
            path=table_path,
            field=extra[0],
        )
    absent = [c for c in features if c not in columns]
    if absent:
        raise InputDataError(f"missing column(s) {', '.join(absent)}; the 'air' and 'wake' inputs need the ego's "
                             f"velocity ({', '.join(features[len(LABEL_FEATURES):])}) in the label table",
                             path=table_path, field=absent[0])
    paired = table["neighbor"].astype(str).to_numpy() != ""
    if not paired.any():
        raise InputDataError(
            "no row has a neighbour (every vehicle flew alone): 'ndp train' needs labels of two or more vehicles "
            "flying together",
            path=table_path,
            field="neighbor",
        )
    table = table[paired].reset_index(drop=True)
    for name in tuple(dict.fromkeys(features + LABEL_TARGETS)):
        values = pd.to_numeric(table[name], errors="coerce").to_numpy(dtype=float)
        bad = ~np.isfinite(values)
        if bad.any():
            row = int(np.flatnonzero(bad)[0])
            raise InputDataError(
                f"{int(bad.sum())} non-finite or non-numeric value(s), first at row {row}; expected finite numbers",
                path=table_path,
                field=name,
            )
    split = table["split"].astype(str)
    unknown = sorted(set(split.unique()) - set(SPLIT_VALUES))
    if unknown:
        raise InputDataError(
            f"unknown split value(s) {unknown[:3]}; expected 'train' or 'test'", path=table_path, field="split"
        )
    return table
