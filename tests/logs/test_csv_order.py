"""CSV logs whose rows are not in time order, or that hold only a header."""

import numpy as np
import pandas as pd
import pytest
from test_ingest import CSV_MAP, flight_streams, write_csv

from ndp_cli.errors import InputDataError
from ndp_cli.logs.ingest import IngestOptions, ingest


@pytest.fixture()
def csv_log(tmp_path):
    log = write_csv(tmp_path / "f.csv", [flight_streams("uav0"), flight_streams("uav1", t0=2.05, phase=1.0)])
    csv_map = tmp_path / "map.toml"
    csv_map.write_text(CSV_MAP)
    return log, csv_map


def test_shuffled_rows_are_sorted_by_time_and_counted(tmp_path, csv_log):
    log, csv_map = csv_log
    ordered = ingest([log], tmp_path / "ordered", IngestOptions(csv_map=csv_map))
    frame = pd.read_csv(log)
    shuffled = tmp_path / "shuffled.csv"
    frame.sample(frac=1.0, random_state=3).to_csv(shuffled, index=False)
    result = ingest([shuffled], tmp_path / "out", IngestOptions(csv_map=csv_map))
    # every row kept: the same table as from the ordered file (it kept 29 of 5,260 rows before)
    assert len(result.flight.table) == len(ordered.flight.table) == 2 * 395
    numeric = [c for c in ordered.flight.table.columns if c != "vehicle"]
    np.testing.assert_allclose(result.flight.table[numeric].to_numpy(), ordered.flight.table[numeric].to_numpy())
    assert result.manifest["dropped_total"].get("out_of_order", 0) == 0
    notes = result.manifest["sources"][0]["notes"]
    assert len(notes) == 2 and all("out of time order, sorted by time" in n for n in notes)
    counts = [int(n.split(": ")[1].split(" of ")[0]) for n in notes]
    assert all(300 < c < 400 for c in counts)  # of 400 rows per vehicle, most land below a running maximum
    assert not ordered.manifest["sources"][0]["notes"]


def test_reversed_time_column_is_sorted(tmp_path, csv_log):
    log, csv_map = csv_log
    reversed_log = tmp_path / "reversed.csv"
    pd.read_csv(log).iloc[::-1].to_csv(reversed_log, index=False)
    result = ingest([reversed_log], tmp_path / "out", IngestOptions(csv_map=csv_map))
    assert len(result.flight.table) == 2 * 395
    assert "399 of 400 rows out of time order" in result.manifest["sources"][0]["notes"][0]


@pytest.mark.parametrize("vehicle", ['column = "id"', 'name = "uav0"'])
def test_header_only_csv_is_one_line_error(tmp_path, csv_log, vehicle):
    """Was 'no vehicles to ingest' (vehicle column) or 'cannot reshape array of size 0' (named vehicle)."""
    log, csv_map = csv_log
    csv_map.write_text(CSV_MAP.replace('column = "id"', vehicle))
    header = tmp_path / "header.csv"
    header.write_text(log.read_text().splitlines()[0] + "\n")
    with pytest.raises(InputDataError, match="no data rows") as info:
        ingest([header], tmp_path / "out", IngestOptions(csv_map=csv_map))
    assert str(header) in str(info.value)
    assert not (tmp_path / "out").exists()
