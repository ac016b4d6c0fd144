"""Reading a sysid recording: a CSV with a header, numeric columns and a strictly increasing time.

Every check raises :class:`~ndp_cli.errors.InputDataError` whose one-line message names
the file, the column and what was expected. Line numbers count the header as line 1.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from ndp_cli.errors import InputDataError


def read_recording(path: str | Path, columns: Sequence[str], time_column: str, min_rows: int = 10) -> pd.DataFrame:
    """Load ``columns`` of the CSV at ``path`` as float64, checked; ``time_column`` must rise strictly."""
    path = Path(path)
    if not path.is_file():
        raise InputDataError("no such file", path=path)
    try:
        frame = pd.read_csv(path, skipinitialspace=True, comment="#")
    except pd.errors.EmptyDataError:
        raise InputDataError("empty file; expected a CSV with a header line", path=path) from None
    except (pd.errors.ParserError, UnicodeDecodeError) as exc:
        raise InputDataError(f"not a readable CSV ({str(exc).splitlines()[0]})", path=path) from None
    frame.columns = [str(c).strip() for c in frame.columns]
    missing = [c for c in columns if c not in frame.columns]
    if missing:
        raise InputDataError(f"missing column (found: {', '.join(frame.columns)})", path=path, field=missing[0])
    out: dict[str, np.ndarray] = {}
    for name in columns:
        raw = frame[name]
        values = pd.to_numeric(raw, errors="coerce").to_numpy(dtype=float)
        bad_text = np.flatnonzero(np.isnan(values) & raw.notna().to_numpy())
        if bad_text.size:
            row = int(bad_text[0])
            raise InputDataError(f"expected a number, got {raw.iloc[row]!r} at line {row + 2}", path=path, field=name)
        nan = np.flatnonzero(~np.isfinite(values))
        if nan.size:
            raise InputDataError(
                f"{nan.size} missing or non-finite value(s) (NaN), first at line {int(nan[0]) + 2}; "
                "expected finite numbers",
                path=path,
                field=name,
            )
        out[name] = values
    if len(frame) < min_rows:
        raise InputDataError(f"only {len(frame)} data rows; expected at least {min_rows}", path=path)
    t = out[time_column]
    dt = np.diff(t)
    repeated = np.flatnonzero(dt == 0)
    backwards = np.flatnonzero(dt < 0)
    if backwards.size:
        i = int(backwards[0])
        raise InputDataError(
            f"time stamps not sorted: {float(t[i + 1]):g} s at line {i + 3} follows {float(t[i]):g} s; "
            "expected strictly increasing times",
            path=path,
            field=time_column,
        )
    if repeated.size:
        i = int(repeated[0])
        raise InputDataError(
            f"repeated time stamp {float(t[i]):g} s at lines {i + 2} and {i + 3}; expected strictly increasing times",
            path=path,
            field=time_column,
        )
    return pd.DataFrame(out)
