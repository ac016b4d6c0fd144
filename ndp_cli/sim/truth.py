"""The SITL's truth file: applied disturbances and true states per vehicle per frame.

Scoring only. Written beside the logs (``truth.parquet``), never sent over
MAVLink. Forces in world ENU (N), torques in body FLU (N m). Each row holds
what was applied over ``[t_s, t_s + dt)``: the disturbances are evaluated once
per frame and held over its physics steps.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from ndp_cli.artifacts import atomic_path
from ndp_cli.sim.disturbances import COMPONENTS, DisturbanceSample

TRUTH_FILE = "truth.parquet"
_XYZ = ("x", "y", "z")


def truth_columns() -> list[str]:
    cols = ["t_s", "vehicle", "fdx_n", "fdy_n", "fdz_n", "taudx_nm", "taudy_nm", "taudz_nm"]
    for c in COMPONENTS:
        cols += [f"{c}_f{a}_n" for a in _XYZ] + [f"{c}_tau{a}_nm" for a in _XYZ]
    cols += ["px_m", "py_m", "pz_m", "vx_mps", "vy_mps", "vz_mps", "qw", "qx", "qy", "qz",
             "wx_radps", "wy_radps", "wz_radps", "rotor1_krpm", "rotor2_krpm", "rotor3_krpm", "rotor4_krpm",
             "impact_mps"]
    return cols


class TruthRecorder:
    def __init__(self, n: int):
        self.n = n
        self._rows: list[np.ndarray] = []

    def record(self, t_s: float, sample: DisturbanceSample, x: np.ndarray, rotor_krpm: np.ndarray,
               impact_mps: np.ndarray) -> None:
        n = self.n
        parts = [np.full((n, 1), t_s), np.arange(n)[:, None], sample.total_force_W_n, sample.total_torque_B_nm]
        for c in COMPONENTS:
            parts += [sample.force_W_n[c], sample.torque_B_nm[c]]
        parts += [x[:, :13], rotor_krpm, np.asarray(impact_mps).reshape(n, 1)]
        self._rows.append(np.concatenate(parts, axis=1))

    def __len__(self) -> int:
        return len(self._rows)

    def to_frame(self) -> pd.DataFrame:
        cols = truth_columns()
        data = np.concatenate(self._rows, axis=0) if self._rows else np.zeros((0, len(cols)))
        frame = pd.DataFrame(data, columns=cols)
        frame["vehicle"] = frame["vehicle"].astype(int)
        return frame

    def write(self, path: str | Path) -> Path:
        path = Path(path)
        with atomic_path(path) as tmp:
            self.to_frame().to_parquet(tmp, index=False)
        return path
