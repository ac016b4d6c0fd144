"""Bad input through every command: exit 2, exactly one ``ERROR:`` line, no traceback, nothing written.

Each case damages an input or passes a bad option, runs the command in-process, and checks that
the command's output (a fresh path, or a copy of a good earlier output of that stage) is unchanged
byte for byte and that no staging folder was left beside it. The last test checks that no case
touched the shared good artifacts.
"""

from __future__ import annotations

import dataclasses
import shutil
import signal
import struct
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from ndp_cli.cli import app

CASE_TIMEOUT_S = 30


def tree(path: Path) -> dict[str, bytes] | None:
    """Every file under ``path`` with its bytes (None when nothing is there)."""
    if not path.exists():
        return None
    if path.is_file():
        return {"": path.read_bytes()}
    return {str(p.relative_to(path)): p.read_bytes() for p in sorted(path.rglob("*")) if p.is_file()}


# --- damaged inputs: each takes the world and the case folder and returns the damaged path ------------


def text(name: str, content: str | bytes) -> Callable[[dict, Path], Path]:
    def make(w: dict, tmp: Path) -> Path:
        path = tmp / name
        path.write_bytes(content.encode() if isinstance(content, str) else content)
        return path

    return make


def truncated(key: str, fraction: float) -> Callable[[dict, Path], Path]:
    def make(w: dict, tmp: Path) -> Path:
        data = Path(w[key]).read_bytes()
        path = tmp / Path(w[key]).name
        path.write_bytes(data[: int(len(data) * fraction)])
        return path

    return make


def garbled(key: str, start: float, length: int = 4096) -> Callable[[dict, Path], Path]:
    def make(w: dict, tmp: Path) -> Path:
        data = bytearray(Path(w[key]).read_bytes())
        i = int(len(data) * start)
        data[i:i + length] = np.random.default_rng(7).integers(0, 256, min(length, len(data) - i), np.uint8).tobytes()
        path = tmp / Path(w[key]).name
        path.write_bytes(bytes(data))
        return path

    return make


def csv_edit(change: Callable[[pd.DataFrame], pd.DataFrame]) -> Callable[[dict, Path], Path]:
    def make(w: dict, tmp: Path) -> Path:
        path = tmp / "flight.csv"
        change(pd.read_csv(w["csv"])).to_csv(path, index=False)
        return path

    return make


def map_edit(old: str, new: str) -> Callable[[dict, Path], Path]:
    def make(w: dict, tmp: Path) -> Path:
        path = tmp / "map.toml"
        content = Path(w["csv_map"]).read_text()
        assert old in content
        path.write_text(content.replace(old, new))
        return path

    return make


def folder_edit(key: str, change: Callable[[Path], None], name: str | None = None) -> Callable[[dict, Path], Path]:
    """A copy of the good folder ``key``, then ``change`` applied to the copy."""

    def make(w: dict, tmp: Path) -> Path:
        path = tmp / (name or Path(w[key]).name)
        shutil.copytree(w[key], path)
        change(path)
        return path

    return make


def parquet_edit(file: str, change: Callable[[pd.DataFrame], pd.DataFrame]) -> Callable[[Path], None]:
    def apply(folder: Path) -> None:
        change(pd.read_parquet(folder / file)).to_parquet(folder / file, index=False)

    return apply


def write(file: str, content: str | bytes) -> Callable[[Path], None]:
    def apply(folder: Path) -> None:
        (folder / file).write_bytes(content.encode() if isinstance(content, str) else content)

    return apply


def remove(file: str) -> Callable[[Path], None]:
    return lambda folder: (folder / file).unlink()


def toml_edit(key: str, old: str, new: str) -> Callable[[dict, Path], Path]:
    def make(w: dict, tmp: Path) -> Path:
        path = tmp / Path(w[key]).name
        content = Path(w[key]).read_text()
        assert old in content, (key, old)
        path.write_text(content.replace(old, new, 1))
        return path

    return make


def set_col(col: str, value: float) -> Callable[[pd.DataFrame], pd.DataFrame]:
    return lambda t: t.assign(**{col: value})


def ulog_damaged_definitions(w: dict, tmp: Path) -> Path:
    """Valid header and definitions padded past 64 KB, then a message size running past the end (pyulog loops)."""
    good = Path(w["ulg"]).read_bytes()
    pos = 16
    while True:
        size, kind = struct.unpack_from("<HB", good, pos)
        if kind == ord("A"):
            break
        pos += 3 + size

    def info(key: str) -> bytes:
        k = f"char[200] {key}".encode()
        payload = bytes([len(k)]) + k + b"x" * 200
        return struct.pack("<HB", len(payload), ord("I")) + payload

    path = tmp / "uav0.ulg"
    path.write_bytes(good[:pos] + b"".join(info(f"p{i}") for i in range(400)) + b"\xff\xff\x01" + bytes(512))
    return path


# --- the table ------------------------------------------------------------------------------------------

MAKERS: dict[str, Callable[[dict, Path], Path]] = {}


@dataclasses.dataclass(frozen=True)
class Case:
    id: str
    args: tuple[str, ...]  # formatted with the world's paths, OUT, and the damaged inputs {bad}
    out: str = "fresh"  # "fresh" (nothing there) or the world key whose good output is copied to OUT first
    expect: str = ""  # a part of the ERROR line
    bad: Callable[[dict, Path], Path] | None = None


def C(id_: str, *args: str, out: str = "fresh", expect: str = "", bad=None) -> Case:
    return Case(id_, tuple(args), out, expect, bad)


ING = ("ingest",)
CASES = [
    # --- ingest: the logs -------------------------------------------------------------------------------
    C("ingest-missing-log", *ING, "{root}/nope.bag", "--out", "{OUT}", expect="nope.bag"),
    C("ingest-empty-file", *ING, "{bad}", "--out", "{OUT}", bad=text("empty.bag", b"")),
    C("ingest-random-bytes", *ING, "{bad}", "--out", "{OUT}",
      bad=text("noise.bag", np.random.default_rng(1).bytes(5000))),
    C("ingest-text-as-mcap", *ING, "{bad}", "--out", "{OUT}", bad=text("notes.mcap", "hello\n")),
    C("ingest-truncated-bag", *ING, "{bad}", "--out", "{OUT}", bad=truncated("bag", 0.5)),
    C("ingest-truncated-bag-header", *ING, "{bad}", "--out", "{OUT}", bad=truncated("bag", 0.001)),
    C("ingest-truncated-mcap", *ING, "{bad}", "--out", "{OUT}", bad=truncated("mcap", 0.5)),
    C("ingest-truncated-mcap-header", *ING, "{bad}", "--out", "{OUT}", bad=truncated("mcap", 0.002)),
    C("ingest-garbled-bag", *ING, "{bad}", "--out", "{OUT}", bad=garbled("bag", 0.3, 200_000)),
    C("ingest-ulog-header-only", *ING, "{bad}", "--out", "{OUT}", bad=truncated("ulg", 0.0002)),
    C("ingest-ulog-damaged-definitions", *ING, "{bad}", "--out", "{OUT}", expect="damaged ULog",
      bad=ulog_damaged_definitions),
    C("ingest-ulog-magic-only", *ING, "{bad}", "--out", "{OUT}", bad=text("x.ulg", b"ULog\x01\x12\x35")),
    C("ingest-empty-folder", *ING, "{bad}", "--out", "{OUT}", bad=lambda w, t: (t / "bagdir").mkdir() or t / "bagdir"),
    C("ingest-odometry-quaternions-zero", *ING, "{bad}", "--csv-map", "{csv_map}", "--out", "{OUT}",
      expect="flight.csv", bad=csv_edit(lambda t: t.assign(qw=0.0, qx=0.0, qy=0.0, qz=0.0))),
    C("ingest-csv-time-reversed-with-nan", *ING, "{bad}", "--csv-map", "{csv_map}", "--out", "{OUT}",
      expect="fewer than 2 valid odometry samples", bad=csv_edit(lambda t: t.assign(
          t=np.where(t.id == "uav0", np.nan, t.t)).iloc[::-1])),
    # --- ingest: CSV and its map ---------------------------------------------------------------------
    C("ingest-csv-without-map", *ING, "{csv}", "--out", "{OUT}", expect="--csv-map"),
    C("ingest-csv-map-missing", *ING, "{csv}", "--csv-map", "{root}/nomap.toml", "--out", "{OUT}",
      expect="nomap.toml"),
    C("ingest-csv-map-not-toml", *ING, "{csv}", "--csv-map", "{bad}", "--out", "{OUT}",
      bad=text("map.toml", "[time\ncolumn = ")),
    C("ingest-csv-map-unknown-table", *ING, "{csv}", "--csv-map", "{bad}", "--out", "{OUT}", expect="unknown table",
      bad=map_edit("[fields]", "[fieldz]")),
    C("ingest-csv-map-no-time", *ING, "{csv}", "--csv-map", "{bad}", "--out", "{OUT}",
      bad=map_edit('column = "t"', 'col = "t"')),
    C("ingest-csv-map-bad-time-unit", *ING, "{csv}", "--csv-map", "{bad}", "--out", "{OUT}", expect="time.unit",
      bad=map_edit('column = "t"', 'column = "t"\nunit = "fortnight"')),
    C("ingest-csv-map-unknown-field", *ING, "{csv}", "--csv-map", "{bad}", "--out", "{OUT}",
      bad=map_edit('px_m = {', 'pq_m = {')),
    C("ingest-csv-map-missing-column", *ING, "{csv}", "--csv-map", "{bad}", "--out", "{OUT}",
      expect="not in the CSV", bad=map_edit('column = "px_m"', 'column = "north"')),
    C("ingest-csv-map-bad-unit", *ING, "{csv}", "--csv-map", "{bad}", "--out", "{OUT}",
      bad=map_edit('{ column = "px_m" }', '{ column = "px_m", unit = "furlong" }')),
    C("ingest-csv-map-bad-frame", *ING, "{csv}", "--csv-map", "{bad}", "--out", "{OUT}",
      bad=map_edit('{ column = "vx_mps" }', '{ column = "vx_mps", frame = "xyz" }')),
    C("ingest-csv-header-only", *ING, "{bad}", "--csv-map", "{csv_map}", "--out", "{OUT}", expect="no data rows",
      bad=csv_edit(lambda t: t.iloc[:0])),
    C("ingest-csv-text-in-position", *ING, "{bad}", "--csv-map", "{csv_map}", "--out", "{OUT}",
      bad=csv_edit(lambda t: t.assign(px_m="left"))),
    C("ingest-csv-text-in-time", *ING, "{bad}", "--csv-map", "{csv_map}", "--out", "{OUT}",
      bad=csv_edit(lambda t: t.assign(t="noon"))),
    C("ingest-csv-time-all-nan", *ING, "{bad}", "--csv-map", "{csv_map}", "--out", "{OUT}", expect="flight.csv",
      bad=csv_edit(lambda t: t.assign(t=np.nan))),
    C("ingest-csv-position-all-nan", *ING, "{bad}", "--csv-map", "{csv_map}", "--out", "{OUT}",
      bad=csv_edit(lambda t: t.assign(pz_m=np.nan))),
    C("ingest-csv-one-row-per-vehicle", *ING, "{bad}", "--csv-map", "{csv_map}", "--out", "{OUT}",
      bad=csv_edit(lambda t: t.groupby("id").head(1))),
    C("ingest-csv-not-csv", *ING, "{bad}", "--csv-map", "{csv_map}", "--out", "{OUT}",
      bad=text("f.csv", b"\x00\x01\x02garbage\xff\xfe")),
    C("ingest-csv-disjoint-vehicles", *ING, "{bad}", "--csv-map", "{csv_map}", "--out", "{OUT}",
      expect="never overlap", bad=csv_edit(lambda t: t.assign(t=t.t + np.where(t.id == "uav1", 1000.0, 0.0)))),
    # --- ingest: options ---------------------------------------------------------------------------
    C("ingest-rate-nan", *ING, "{mcap}", "--rate-hz", "nan", "--out", "{OUT}", expect="--rate-hz"),
    C("ingest-rate-negative", *ING, "{mcap}", "--rate-hz", "-5", "--out", "{OUT}", expect="--rate-hz"),
    C("ingest-rate-zero", *ING, "{mcap}", "--rate-hz", "0", "--out", "{OUT}", expect="--rate-hz"),
    C("ingest-rate-inf", *ING, "{mcap}", "--rate-hz", "inf", "--out", "{OUT}", expect="--rate-hz"),
    C("ingest-rate-text", *ING, "{mcap}", "--rate-hz", "fast", "--out", "{OUT}", expect="--rate-hz"),
    C("ingest-max-gap-below-one", *ING, "{mcap}", "--max-gap", "0.5", "--out", "{OUT}", expect="--max-gap"),
    C("ingest-max-gap-nan", *ING, "{mcap}", "--max-gap", "nan", "--out", "{OUT}", expect="--max-gap"),
    C("ingest-vehicle-missing", *ING, "{mcap}", "--vehicle", "{root}/novehicle.toml", "--out", "{OUT}",
      expect="novehicle.toml"),
    C("ingest-vehicle-bad", *ING, "{mcap}", "--vehicle", "{bad}", "--out", "{OUT}",
      bad=toml_edit("vehicle", "mass_kg", "mass_lb")),
    C("ingest-topics-missing", *ING, "{mcap}", "--topics", "{root}/notopics.toml", "--out", "{OUT}"),
    C("ingest-topics-bad-stream", *ING, "{mcap}", "--topics", "{bad}", "--out", "{OUT}",
      bad=text("topics.toml", '[topics]\nodom = "x"\n')),
    C("ingest-topics-absent", *ING, "{mcap}", "--topics", "{bad}", "--out", "{OUT}", expect="topics present",
      bad=text("topics.toml", '[topics]\nodometry = "mavros/odometry/in"\n')),
    C("ingest-no-logs", *ING, "--out", "{OUT}", expect="logs"),
    C("ingest-no-out", *ING, "{mcap}", expect="--out"),
    C("ingest-unknown-option", *ING, "{mcap}", "--out", "{OUT}", "--speed", "2", expect="--speed"),
    # --- ingest: the output folder -----------------------------------------------------------------
    C("ingest-out-holds-the-log", *ING, "{mcap}", "--out", "{root}/logs", expect="would delete that input"),
    C("ingest-out-holds-the-log-overwrite", *ING, "{mcap}", "--out", "{root}/logs", "--overwrite",
      expect="would delete that input"),
    C("ingest-out-is-the-log", *ING, "{mcap}", "--out", "{mcap}", expect="would delete that input"),
    C("ingest-out-is-the-world", *ING, "{mcap}", "--out", "{root}", "--overwrite", expect="would delete"),
    C("ingest-out-user-folder", *ING, "{mcap}", "--out", "{OUT}", out="foreign", expect="not written by ndp"),
    C("ingest-out-other-stage", *ING, "{mcap}", "--out", "{OUT}", out="labels", expect="'ndp label'"),
    C("ingest-out-a-file", *ING, "{mcap}", "--out", "{OUT}", out="vehicle", expect="not a folder"),
    C("ingest-out-under-a-file", *ING, "{mcap}", "--out", "{vehicle}/sub", expect="vehicle.toml"),
    C("ingest-out-vehicle-is-inside", *ING, "{mcap}", "--vehicle", "{OUT}/vehicle.toml", "--out", "{OUT}",
      out="ingest", expect="would delete"),
    # --- label ---------------------------------------------------------------------------------------
    C("label-missing-folder", "label", "{root}/noflight", "--out", "{OUT}", out="labels", expect="noflight"),
    C("label-user-folder", "label", "{foreign}", "--out", "{OUT}", out="labels", expect="user_data"),
    C("label-wrong-stage", "label", "{labels}", "--out", "{OUT}", out="labels"),
    C("label-manifest-version", "label", "{bad}", "--out", "{OUT}", out="labels", expect="schema version",
      bad=folder_edit("ingest", lambda f: (f / "manifest.json").write_text(
          (f / "manifest.json").read_text().replace('"schema_version": ', '"schema_version": 9')))),
    C("label-table-missing", "label", "{bad}", "--out", "{OUT}", out="labels", expect="flight.parquet",
      bad=folder_edit("ingest", remove("flight.parquet"))),
    C("label-table-garbage", "label", "{bad}", "--out", "{OUT}", out="labels", expect="flight.parquet",
      bad=folder_edit("ingest", write("flight.parquet", b"PAR1 not really"))),
    C("label-table-truncated", "label", "{bad}", "--out", "{OUT}", out="labels", expect="flight.parquet",
      bad=folder_edit("ingest", lambda f: (f / "flight.parquet").write_bytes(
          (f / "flight.parquet").read_bytes()[:5000]))),
    C("label-table-no-qw", "label", "{bad}", "--out", "{OUT}", out="labels", expect="qw",
      bad=folder_edit("ingest", parquet_edit("flight.parquet", lambda t: t.drop(columns=["qw"])))),
    C("label-vz-all-nan", "label", "{bad}", "--out", "{OUT}", out="labels", expect="vz_mps",
      bad=folder_edit("ingest", parquet_edit("flight.parquet", set_col("vz_mps", np.nan)))),
    C("label-rotors-all-nan", "label", "{bad}", "--out", "{OUT}", out="labels",
      bad=folder_edit("ingest", parquet_edit("flight.parquet", lambda t: t.assign(
          rotor1_krpm=np.nan, rotor2_krpm=np.nan, rotor3_krpm=np.nan, rotor4_krpm=np.nan)))),
    C("label-empty-table", "label", "{bad}", "--out", "{OUT}", out="labels",
      bad=folder_edit("ingest", parquet_edit("flight.parquet", lambda t: t.iloc[:0]))),
    C("label-split-unknown", "label", "{ingest}", "--split", "shuffle", "--out", "{OUT}", out="labels",
      expect="split"),
    C("label-test-fraction-zero", "label", "{ingest}", "--test-fraction", "0", "--out", "{OUT}", out="labels"),
    C("label-test-fraction-one", "label", "{ingest}", "--test-fraction", "1.5", "--out", "{OUT}", out="labels"),
    C("label-test-fraction-nan", "label", "{ingest}", "--test-fraction", "nan", "--out", "{OUT}", out="labels"),
    C("label-block-zero", "label", "{ingest}", "--block-s", "0", "--out", "{OUT}", out="labels", expect="block"),
    C("label-block-nan", "label", "{ingest}", "--block-s", "nan", "--out", "{OUT}", out="labels", expect="block"),
    C("label-block-negative", "label", "{ingest}", "--block-s", "-10", "--out", "{OUT}", out="labels"),
    C("label-block-too-long", "label", "{ingest}", "--block-s", "1000", "--out", "{OUT}", out="labels",
      expect="no test rows"),
    C("label-tau-negative", "label", "{ingest}", "--tau", "-1", "--out", "{OUT}", out="labels", expect="tau"),
    C("label-tau-nan", "label", "{ingest}", "--tau", "nan", "--out", "{OUT}", out="labels", expect="tau"),
    C("label-seed-text", "label", "{ingest}", "--seed", "one", "--out", "{OUT}", out="labels", expect="--seed"),
    C("label-vehicle-missing", "label", "{ingest}", "--vehicle", "{root}/nov.toml", "--out", "{OUT}", out="labels"),
    C("label-vehicle-negative-mass", "label", "{ingest}", "--vehicle", "{bad}", "--out", "{OUT}", out="labels",
      expect="mass", bad=toml_edit("vehicle", "mass_kg = ", "mass_kg = -")),
    C("label-out-is-the-input", "label", "{ingest}", "--out", "{ingest}", expect="would delete that input"),
    C("label-out-user-folder", "label", "{ingest}", "--out", "{OUT}", out="foreign", expect="not written by ndp"),
    C("label-out-other-stage", "label", "{ingest}", "--out", "{OUT}", out="ingest", expect="'ndp ingest'"),
    C("label-stray-argument", "label", "{ingest}", "3", "--out", "{OUT}", out="labels", expect="3: no such file"),
    # --- train ---------------------------------------------------------------------------------------
    C("train-missing-labels", "train", "{root}/nolabels", "--out", "{OUT}", out="train", expect="nolabels"),
    C("train-labels-user-folder", "train", "{foreign}", "--out", "{OUT}", out="train"),
    C("train-labels-are-flights", "train", "{ingest}", "--out", "{OUT}", out="train"),
    C("train-labels-garbage", "train", "{bad}", "--out", "{OUT}", out="train", expect="labels.parquet",
      bad=folder_edit("train_labels", write("labels.parquet", b"not parquet"))),
    C("train-labels-no-split", "train", "{bad}", "--out", "{OUT}", out="train", expect="split",
      bad=folder_edit("train_labels", parquet_edit("labels.parquet", lambda t: t.drop(columns=["split"])))),
    C("train-labels-nan-force", "train", "{bad}", "--out", "{OUT}", out="train", expect="fdz_n",
      bad=folder_edit("train_labels", parquet_edit("labels.parquet", set_col("fdz_n", np.nan)))),
    C("train-labels-empty", "train", "{bad}", "--out", "{OUT}", out="train",
      bad=folder_edit("train_labels", parquet_edit("labels.parquet", lambda t: t.iloc[:0]))),
    C("train-labels-no-test-rows", "train", "{bad}", "--out", "{OUT}", out="train",
      bad=folder_edit("train_labels", parquet_edit("labels.parquet", lambda t: t.assign(split="train")))),
    C("train-gamma-negative", "train", "{train_labels}", "--gamma", "-1", "--out", "{OUT}", out="train",
      expect="γ"),
    C("train-gamma-nan", "train", "{train_labels}", "--gamma", "nan", "--out", "{OUT}", out="train", expect="γ"),
    C("train-gamma-inf", "train", "{train_labels}", "--gamma", "0", "inf", "--out", "{OUT}", out="train",
      expect="γ"),
    C("train-gamma-text", "train", "{train_labels}", "--gamma", "0", "four", "--out", "{OUT}", out="train",
      expect="four"),
    C("train-gamma-repeated", "train", "{train_labels}", "--gamma", "2", "2", "--out", "{OUT}", out="train",
      expect="repeat"),
    C("train-seed-stray-number", "train", "{train_labels}", "--seed", "1", "3", "--out", "{OUT}", out="train",
      expect="(3)"),
    C("train-stray-number", "train", "{train_labels}", "3", "--out", "{OUT}", out="train", expect="(3)"),
    C("train-seed-repeated", "train", "{train_labels}", "--seed", "1", "--seed", "1", "--out", "{OUT}",
      out="train", expect="repeat"),
    C("train-hidden-text", "train", "{train_labels}", "--hidden", "32,x", "--out", "{OUT}", out="train",
      expect="--hidden"),
    C("train-hidden-zero", "train", "{train_labels}", "--hidden", "0", "--out", "{OUT}", out="train"),
    C("train-hidden-negative", "train", "{train_labels}", "--hidden", "16,-4", "--out", "{OUT}", out="train"),
    C("train-epochs-zero", "train", "{train_labels}", "--epochs", "0", "--out", "{OUT}", out="train",
      expect="--epochs"),
    C("train-device", "train", "{train_labels}", "--device", "tpu", "--out", "{OUT}", out="train",
      expect="--device"),
    C("train-executor", "train", "{train_labels}", "--executor", "slurm", "--out", "{OUT}", out="train",
      expect="executor"),
    C("train-workers-zero", "train", "{train_labels}", "--workers", "0", "--out", "{OUT}", out="train",
      expect="--workers"),
    C("train-max-wall-nan", "train", "{train_labels}", "--max-wall-s", "nan", "--out", "{OUT}", out="train",
      expect="--max-wall-s"),
    C("train-max-wall-negative", "train", "{train_labels}", "--max-wall-s", "-1", "--out", "{OUT}", out="train",
      expect="--max-wall-s"),
    C("train-out-is-labels", "train", "{train_labels}", "--out", "{train_labels}", "--overwrite",
      expect="would delete that input"),
    C("train-out-user-folder", "train", "{train_labels}", "--out", "{OUT}", out="foreign",
      expect="not written by ndp"),
    C("train-out-other-stage", "train", "{train_labels}", "--out", "{OUT}", out="labels", expect="'ndp label'"),
    # --- diagnose ------------------------------------------------------------------------------------
    C("diagnose-missing", "diagnose", "{root}/noflights", "--out", "{OUT}", expect="noflights"),
    C("diagnose-user-folder", "diagnose", "{foreign}", "--out", "{OUT}"),
    C("diagnose-no-qx", "diagnose", "{bad}", "--out", "{OUT}", expect="qx",
      bad=folder_edit("ingest", parquet_edit("flight.parquet", lambda t: t.drop(columns=["qx"])))),
    C("diagnose-all-nan-column", "diagnose", "{bad}", "--out", "{OUT}", expect="vz_mps",
      bad=folder_edit("ingest", parquet_edit("flight.parquet", set_col("vz_mps", np.nan)))),
    C("diagnose-garbage-table", "diagnose", "{bad}", "--out", "{OUT}", expect="flight.parquet",
      bad=folder_edit("ingest", write("flight.parquet", b"nope"))),
    C("diagnose-short", "diagnose", "{bad}", "--out", "{OUT}", expect="cross-validation",
      bad=folder_edit("ingest", parquet_edit("flight.parquet", lambda t: t[t.t_s < t.t_s.min() + 3.0]))),
    C("diagnose-vehicle-missing", "diagnose", "{ingest}", "--vehicle", "{root}/nov.toml", "--out", "{OUT}"),
    C("diagnose-model-unknown-effect", "diagnose", "{ingest}", "--model", "{bad}", "--out", "{OUT}",
      bad=text("model.toml", "")),
    C("diagnose-candidate-unknown", "diagnose", "{ingest}", "--candidate", "gremlins", "--out", "{OUT}",
      expect="gremlins"),
    C("diagnose-min-gain-nan", "diagnose", "{ingest}", "--min-gain", "nan", "--out", "{OUT}", expect="min"),
    C("diagnose-out-is-input", "diagnose", "{ingest}", "--out", "{ingest}", expect="would delete that input"),
    C("diagnose-out-user-folder", "diagnose", "{ingest}", "--out", "{OUT}", out="foreign",
      expect="not written by ndp"),
    # --- report --------------------------------------------------------------------------------------
    C("report-missing", "report", "{root}/norun", "--out", "{OUT}", out="report", expect="norun"),
    C("report-text-file", "report", "{bad}", "--out", "{OUT}", out="report", bad=text("notes.txt", "hi")),
    C("report-user-folder", "report", "{foreign}", "--out", "{OUT}", out="report"),
    C("report-flights-folder", "report", "{ingest}", "--out", "{OUT}", out="report"),
    C("report-run-no-summary", "report", "{bad}", "--out", "{OUT}", out="report",
      bad=folder_edit("fly_nmpc", remove("manifest.json"))),
    C("report-run-table-garbage", "report", "{bad}", "--out", "{OUT}", out="report",
      bad=folder_edit("fly_nmpc", write("rounds/round_01/tracking.parquet", b"garbage"))),
    C("report-run-metrics-not-json", "report", "{bad}", "{fly_ndp}", "--out", "{OUT}", out="report",
      bad=folder_edit("fly_nmpc", write("summary.json", "{"))),
    C("report-train-metrics-not-json", "report", "{bad}", "--out", "{OUT}", out="report",
      bad=folder_edit("train", write("metrics.json", "[1, 2"))),
    C("report-csv-no-columns", "report", "{bad}", "--out", "{OUT}", out="report", bad=text("t.csv", "a,b\n1,2\n")),
    C("report-zone-radius-negative", "report", "{fly_nmpc}", "--zone-radius-m", "-1", "--out", "{OUT}",
      out="report", expect="zone"),
    C("report-zone-radius-nan", "report", "{fly_nmpc}", "--zone-radius-m", "nan", "--out", "{OUT}",
      out="report", expect="zone"),
    C("report-jump-window-nan", "report", "{fly_nmpc}", "--jump-window-s", "nan", "--out", "{OUT}",
      out="report", expect="jump"),
    C("report-baseline-unknown", "report", "{fly_nmpc}", "{fly_ndp}", "--baseline", "pid", "--out", "{OUT}",
      out="report", expect="pid"),
    C("report-reference-missing", "report", "{fly_nmpc}", "--reference", "{root}/noref.csv", "--out", "{OUT}",
      out="report", expect="noref"),
    C("report-out-is-input", "report", "{fly_nmpc}", "--out", "{fly_nmpc}", expect="would delete that input"),
    C("report-out-user-folder", "report", "{fly_nmpc}", "--out", "{OUT}", out="foreign",
      expect="not written by ndp"),
    # --- fly (what exists before a flight) ------------------------------------------------------------
    C("fly-plan-missing", "fly", "{root}/noplan.toml", "--sitl", "--lockstep", "--out", "{OUT}", expect="noplan"),
    C("fly-plan-not-toml", "fly", "{bad}", "--sitl", "--lockstep", "--out", "{OUT}", bad=text("p.toml", "rounds = [")),
    C("fly-plan-unknown-key", "fly", "{bad}", "--sitl", "--lockstep", "--out", "{OUT}", expect="roundz",
      bad=toml_edit("plan", "rounds = 3", "roundz = 3")),
    C("fly-plan-negative-rounds", "fly", "{bad}", "--sitl", "--lockstep", "--out", "{OUT}", expect="rounds",
      bad=toml_edit("plan", "rounds = 3", "rounds = -3")),
    C("fly-plan-waypoint-outside", "fly", "{bad}", "--sitl", "--lockstep", "--out", "{OUT}",
      bad=toml_edit("plan", "[1.5, 0.0, 1.0]", "[15.0, 0.0, 1.0]")),
    C("fly-rate-nan", "fly", "{plan}", "--sitl", "--lockstep", "--rate-hz", "nan", "--out", "{OUT}",
      expect="--rate-hz"),
    C("fly-rate-negative", "fly", "{plan}", "--sitl", "--lockstep", "--rate-hz", "-5", "--out", "{OUT}",
      expect="--rate-hz"),
    C("fly-rate-zero", "fly", "{plan}", "--sitl", "--lockstep", "--rate-hz", "0", "--out", "{OUT}",
      expect="rate"),
    C("fly-rate-text", "fly", "{plan}", "--sitl", "--lockstep", "--rate-hz", "fast", "--out", "{OUT}",
      expect="--rate-hz"),
    C("fly-controller-unknown", "fly", "{plan}", "--sitl", "--lockstep", "--controller", "pid", "--out", "{OUT}",
      expect="pid"),
    C("fly-ndp-without-model", "fly", "{plan}", "--sitl", "--lockstep", "--controller", "ndp-nmpc", "--out",
      "{OUT}", expect="--model"),
    C("fly-adaptive-without-model", "fly", "{plan}", "--sitl", "--lockstep", "--controller", "ndp-nmpc-adaptive",
      "--out", "{OUT}", expect="--model"),
    C("fly-controller-typo", "fly", "{plan}", "--sitl", "--lockstep", "--controller", "nmpc-adaptive", "--out",
      "{OUT}", expect="nmpc-observer"),
    C("fly-adapt-gain-min-above-one", "fly", "{plan}", "--sitl", "--lockstep", "--controller", "ndp-nmpc-adaptive",
      "--model", "{bundle}", "--adapt", "gain_min=1.5", "--out", "{OUT}", expect="adaptation.gain_min"),
    C("fly-adapt-gain-max-nan", "fly", "{plan}", "--sitl", "--lockstep", "--controller", "ndp-nmpc-adaptive",
      "--model", "{bundle}", "--adapt", "gain_max=nan", "--out", "{OUT}", expect="adaptation.gain_max"),
    C("fly-adapt-unknown-key", "fly", "{plan}", "--sitl", "--lockstep", "--controller", "ndp-nmpc-adaptive",
      "--model", "{bundle}", "--adapt", "gain=2", "--out", "{OUT}", expect="adaptation.gain"),
    C("fly-adapt-not-a-number", "fly", "{plan}", "--sitl", "--lockstep", "--controller", "ndp-nmpc-adaptive",
      "--model", "{bundle}", "--adapt", "clamp_timeout_s=long", "--out", "{OUT}", expect="adaptation.clamp_timeout_s"),
    C("fly-adapt-no-value", "fly", "{plan}", "--sitl", "--lockstep", "--controller", "ndp-nmpc-adaptive",
      "--model", "{bundle}", "--adapt", "gain_max", "--out", "{OUT}", expect="KEY=VALUE"),
    C("fly-observer-bandwidth-zero", "fly", "{plan}", "--sitl", "--lockstep", "--controller", "nmpc-observer",
      "--observer", "bandwidth_hz=0", "--out", "{OUT}", expect="observer.bandwidth_hz"),
    C("fly-model-missing", "fly", "{plan}", "--sitl", "--lockstep", "--controller", "ndp-nmpc", "--model",
      "{root}/nomodel", "--out", "{OUT}", expect="nomodel"),
    C("fly-model-weights-not-zip", "fly", "{plan}", "--sitl", "--lockstep", "--controller", "ndp-nmpc", "--model",
      "{bad}", "--out", "{OUT}", expect="model.npz", bad=folder_edit("bundle", write("model.npz", b"not a zip"))),
    C("fly-model-meta-not-json", "fly", "{plan}", "--sitl", "--lockstep", "--controller", "ndp-nmpc", "--model",
      "{bad}", "--out", "{OUT}", expect="meta.json", bad=folder_edit("bundle", write("meta.json", "{"))),
    C("fly-rounds-zero", "fly", "{plan}", "--sitl", "--lockstep", "--rounds", "0", "--out", "{OUT}",
      expect="rounds"),
    C("fly-gating-negative", "fly", "{plan}", "--sitl", "--lockstep", "--gating-m", "-1", "--out", "{OUT}",
      expect="gating"),
    C("fly-gating-nan", "fly", "{plan}", "--sitl", "--lockstep", "--gating-m", "nan", "--out", "{OUT}",
      expect="gating"),
    C("fly-sitl-and-connect", "fly", "{plan}", "--sitl", "--connect", "udpin:0.0.0.0:14540", "--out", "{OUT}"),
    C("fly-neither-sitl-nor-connect", "fly", "{plan}", "--out", "{OUT}", expect="--sitl"),
    C("fly-scenario-missing", "fly", "{plan}", "--sitl", "--lockstep", "--scenario", "{root}/nos.toml", "--out",
      "{OUT}", expect="nos.toml"),
    C("fly-vehicle-bad", "fly", "{plan}", "--sitl", "--lockstep", "--vehicle", "{bad}", "--out", "{OUT}",
      bad=toml_edit("vehicle", "mass_kg", "mass_lb")),
    C("fly-executor-unknown", "fly", "{plan}", "--sitl", "--lockstep", "--executor", "slurm", "--out", "{OUT}",
      expect="executor"),
    C("fly-out-holds-plan", "fly", "{plan}", "--sitl", "--lockstep", "--out", "{root}", "--overwrite",
      expect="would delete that input"),
    C("fly-out-user-folder", "fly", "{plan}", "--sitl", "--lockstep", "--out", "{OUT}", out="foreign",
      expect="not written by ndp"),
    # --- sitl ------------------------------------------------------------------------------------------
    C("collect-duration-zero", "sitl", "collect", "--duration", "0", "--out", "{OUT}", expect="--duration"),
    C("collect-duration-nan", "sitl", "collect", "--duration", "nan", "--out", "{OUT}", expect="duration"),
    C("collect-formats", "sitl", "collect", "--duration", "5", "--formats", "avi", "--out", "{OUT}",
      expect="--formats"),
    C("collect-scenario-missing", "sitl", "collect", "--scenario", "{root}/nos.toml", "--out", "{OUT}",
      expect="nos.toml"),
    C("collect-scenario-unknown-key", "sitl", "collect", "--scenario", "{bad}", "--out", "{OUT}",
      bad=text("s.toml", "[timing]\nphysics_hz = 400\nwarp = 2\n")),
    C("collect-out-holds-scenario", "sitl", "collect", "--duration", "5", "--scenario", "{scenario}", "--out",
      "{root}", "--overwrite", expect="would delete"),
    C("collect-out-user-folder", "sitl", "collect", "--duration", "5", "--out", "{OUT}", out="foreign",
      expect="not written by ndp"),
    C("serve-vehicles-zero", "sitl", "serve", "--vehicles", "0", "--duration", "1", expect="vehicles"),
    C("serve-vehicles-many", "sitl", "serve", "--vehicles", "99", "--duration", "1", expect="vehicles"),
    C("serve-scenario-bad", "sitl", "serve", "--scenario", "{bad}", "--duration", "1",
      bad=text("s.toml", "seed = 'x'\n")),
    C("sysid-data-scenario-missing", "sitl", "sysid-data", "--scenario", "{root}/nos.toml", "--out", "{OUT}",
      expect="nos.toml"),
    # --- sysid, vehicle --------------------------------------------------------------------------------
    C("loadcell-missing", "sysid", "loadcell", "{root}/nocell.csv", "--update", "{OUT}", out="vehicle",
      expect="nocell.csv"),
    C("loadcell-empty", "sysid", "loadcell", "{bad}", "--update", "{OUT}", out="vehicle", bad=text("c.csv", "")),
    C("loadcell-header-only", "sysid", "loadcell", "{bad}", "--update", "{OUT}", out="vehicle",
      bad=text("c.csv", "t_s,rpm_a,rpm_b,force_n,torque_nm\n")),
    C("loadcell-column-missing", "sysid", "loadcell", "{loadcell}", "--time-column", "time", "--update", "{OUT}",
      out="vehicle", expect="time"),
    C("loadcell-binary", "sysid", "loadcell", "{bad}", "--update", "{OUT}", out="vehicle",
      bad=text("c.csv", b"\x89PNG\r\n\x1a\n\x00\x00")),
    C("loadcell-update-missing", "sysid", "loadcell", "{loadcell}", "--update", "{root}/nov.toml", expect="nov"),
    C("bifilar-mass-negative", "sysid", "bifilar", "{bifilar}", "--axis", "x", "--mass-kg", "-1",
      "--wire-separation-m", "0.3", "--wire-length-m", "1", "--update", "{OUT}", out="vehicle", expect="mass"),
    C("bifilar-mass-nan", "sysid", "bifilar", "{bifilar}", "--axis", "x", "--mass-kg", "nan",
      "--wire-separation-m", "0.3", "--wire-length-m", "1", "--update", "{OUT}", out="vehicle", expect="mass"),
    C("bifilar-length-zero", "sysid", "bifilar", "{bifilar}", "--axis", "x", "--mass-kg", "1.5",
      "--wire-separation-m", "0.3", "--wire-length-m", "0", "--update", "{OUT}", out="vehicle", expect="length"),
    C("bifilar-axis", "sysid", "bifilar", "{bifilar}", "--axis", "w", "--mass-kg", "1.5",
      "--wire-separation-m", "0.3", "--wire-length-m", "1", "--update", "{OUT}", out="vehicle", expect="--axis"),
    C("vehicle-missing", "vehicle", "show", "{root}/nov.toml", expect="nov.toml"),
    C("vehicle-not-toml", "vehicle", "show", "{bad}", bad=text("v.toml", "mass_kg = = 1")),
    C("vehicle-unknown-key", "vehicle", "show", "{bad}", bad=toml_edit("vehicle", "mass_kg", "mass_lb")),
    C("vehicle-negative-mass", "vehicle", "show", "{bad}", expect="mass",
      bad=toml_edit("vehicle", "mass_kg = ", "mass_kg = -")),
    # --- sweep, root -----------------------------------------------------------------------------------
    C("sweep-grid-missing", "sweep", "{root}/nogrid.toml", "--out", "{OUT}", expect="nogrid"),
    C("sweep-grid-not-toml", "sweep", "{bad}", "--out", "{OUT}", bad=text("g.toml", "[sweep\n")),
    C("sweep-stage-unknown", "sweep", "{bad}", "--out", "{OUT}", expect="stage",
      bad=toml_edit("grid", 'stage = "train"', 'stage = "bake"')),
    C("sweep-executor-unknown", "sweep", "{grid}", "--executor", "slurm", "--out", "{OUT}", expect="executor"),
    C("sweep-retries-negative", "sweep", "{grid}", "--retries", "-1", "--out", "{OUT}", expect="--retries"),
    C("sweep-out-holds-grid", "sweep", "{grid}", "--out", "{root}", "--overwrite", expect="would delete"),
    C("sweep-out-user-folder", "sweep", "{grid}", "--out", "{OUT}", out="foreign", expect="not written by ndp"),
    C("root-unknown-command", "bake", expect="bake"),
    C("root-unknown-option", "--colour", "ingest", expect="--colour"),
]


def _format(args: tuple[str, ...], w: dict, out: Path, bad: Path | None) -> list[str]:
    values = {k: str(v) for k, v in w.items() if k != "snapshot"} | {"OUT": str(out), "bad": str(bad)}
    return [a.format(**values) for a in args]


class _CaseTimeout(Exception):
    pass


def _alarm(signum, frame):
    raise _CaseTimeout(f"the case ran past {CASE_TIMEOUT_S} s")


def test_the_table_is_large_and_its_ids_unique():
    assert len(CASES) >= 120
    assert len({c.id for c in CASES}) == len(CASES)


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_bad_input(case: Case, world, tmp_path):
    bad = case.bad(world, tmp_path) if case.bad is not None else None
    out = tmp_path / "out"
    if case.out != "fresh":
        src = Path(world[case.out])
        (shutil.copytree if src.is_dir() else shutil.copy)(src, out)
    args = _format(case.args, world, out, bad)
    before = tree(out)
    beside = sorted(p.name for p in tmp_path.iterdir())
    previous = signal.signal(signal.SIGALRM, _alarm)
    signal.alarm(CASE_TIMEOUT_S)
    try:
        res = CliRunner().invoke(app, args)
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)
    output = res.output
    assert not isinstance(res.exception, _CaseTimeout), f"{case.id}: ran past {CASE_TIMEOUT_S} s"
    assert res.exit_code == 2, f"{case.id}: exit {res.exit_code}\n{output}"
    errors = [line for line in output.splitlines() if "ERROR:" in line]
    assert len(errors) == 1 and errors[0].startswith("ERROR: "), f"{case.id}: {output}"
    assert "Traceback" not in output, output
    assert case.expect in errors[0], f"{case.id}: expected {case.expect!r} in {errors[0]!r}"
    assert tree(out) == before, f"{case.id}: the output changed"
    assert sorted(p.name for p in tmp_path.iterdir()) == beside, f"{case.id}: something was left beside"


def test_no_case_touched_the_good_artifacts(world):
    """Run last: every case pointed at the shared artifacts (their --out included) left them as they were."""
    import json

    assert json.loads((world["ingest"] / "manifest.json").read_text())["stage"] == "ingest"
    snapshot = world["snapshot"]
    assert {k: tree(Path(world[k])) for k in snapshot} == snapshot
