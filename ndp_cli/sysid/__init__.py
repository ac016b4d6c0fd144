"""Parameter identification: rotor coefficients from a load cell, inertia from a bifilar pendulum."""

from ndp_cli.sysid.bifilar import BifilarOptions, BifilarResult, identify_bifilar, identify_bifilar_csv
from ndp_cli.sysid.loadcell import LoadCellOptions, LoadCellResult, identify_loadcell, identify_loadcell_csv
from ndp_cli.sysid.recordings import simulate_bifilar, simulate_loadcell, write_recording_csv
from ndp_cli.sysid.update import apply_bifilar, apply_loadcell

__all__ = [
    "BifilarOptions",
    "BifilarResult",
    "LoadCellOptions",
    "LoadCellResult",
    "apply_bifilar",
    "apply_loadcell",
    "identify_bifilar",
    "identify_bifilar_csv",
    "identify_loadcell",
    "identify_loadcell_csv",
    "simulate_bifilar",
    "simulate_loadcell",
    "write_recording_csv",
]
