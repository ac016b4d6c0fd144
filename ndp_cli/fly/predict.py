"""The NDP-NMPC disturbance sequence: the network's force on the ego at every prediction node.

At node k (time ``t + k dt_pred``) the input of the network is
``[p_other,k - p_ego,k, v_other,k - v_ego,k]`` (world ENU) from each neighbour's
shared predicted states and the ego's own predicted states; the output is the
force on the ego (N, world ENU). A neighbour counts at a node only where its
horizontal distance is within the gating radius (the authors' gating, 1 m);
with ``above_only`` (default) also only where it is higher than the ego by
more than ``min_height_m``, since a downwash falls; the forces of several neighbours add up.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ndp_cli.errors import ArtifactError
from ndp_cli.fly.bus import SharedPlan
from ndp_cli.tables import LABEL_FEATURES, LABEL_TARGETS


class DownwashPredictor:
    def __init__(self, bundle_path: str | Path, gating_radius_m: float = 1.0, above_only: bool = True,
                 min_height_m: float = 0.1):
        from ndp_cli.learn.bundle import load_bundle

        self.bundle = load_bundle(bundle_path)
        meta = self.bundle.meta
        inputs = [d.get("name") for d in meta.get("inputs", [])] or list(LABEL_FEATURES)
        outputs = [d.get("name") for d in meta.get("outputs", [])] or list(LABEL_TARGETS)
        if list(inputs) != list(LABEL_FEATURES) or list(outputs) != list(LABEL_TARGETS):
            raise ArtifactError(f"inputs {inputs} and outputs {outputs}; expected {list(LABEL_FEATURES)} -> "
                                f"{list(LABEL_TARGETS)}", path=bundle_path, field="inputs")
        self.gating_radius_m = float(gating_radius_m)
        self.above_only = bool(above_only)
        self.min_height_m = float(min_height_m)

    def sequence(self, t_nodes_s: np.ndarray, own_states: np.ndarray, neighbours: list[SharedPlan]) -> np.ndarray:
        """Force (N+1, 3) at ``t_nodes_s`` given the ego's states (N+1, 10) there and the neighbours' plans."""
        out = np.zeros((len(t_nodes_s), 3))
        for nb in neighbours:
            other = nb.at(t_nodes_s)
            d = np.empty((len(t_nodes_s), 6))
            d[:, 0:3] = other[:, 0:3] - own_states[:, 0:3]
            d[:, 3:6] = other[:, 3:6] - own_states[:, 3:6]
            gate = np.hypot(d[:, 0], d[:, 1]) <= self.gating_radius_m
            if self.above_only:
                gate &= d[:, 2] > self.min_height_m
            if np.any(gate):
                out[gate] += self.bundle.predict(d[gate])
        return out
