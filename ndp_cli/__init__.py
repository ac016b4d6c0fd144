"""ndp: data and experiment pipeline for quadrotor close-proximity flight."""

__version__ = "0.1.0"
