"""The NDP-NMPC disturbance sequence: the network's force on the ego at every prediction node.

At node k (time ``t + k dt_pred``) the input of the network is
``[p_other,k - p_ego,k, v_other,k - v_ego,k]`` (world ENU) from each neighbour's
shared predicted states and the ego's own predicted states, and for a bundle of the ``air`` or ``wake`` inputs
(:data:`ndp_cli.tables.INPUT_SETS`) the ego's own predicted velocity ``v_ego,k`` after them; the output is the
force on the ego (N, world ENU). A neighbour counts at a node only where its
horizontal distance is within the gating radius (the authors' gating, 1 m);
with ``above_only`` (default) also only where it is higher than the ego by
more than ``min_height_m``, since a downwash falls. The disturbance sequence is the sum over the gated
neighbours of the pairwise force (the downwash of several vehicles adds up), computed as one batch per
step: every neighbour's states gathered at the nodes at once and one network evaluation on every gated
(neighbour, node) row (with one neighbour, the bundle's float64 evaluation exactly as before; with
several, in float32).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ndp_cli.errors import ArtifactError
from ndp_cli.fly.bus_records import SharedPlan
from ndp_cli.tables import LABEL_TARGETS


class DownwashPredictor:
    def __init__(self, bundle_path: str | Path, gating_radius_m: float = 1.0, above_only: bool = True,
                 min_height_m: float = 0.1):
        from ndp_cli.model.bundle import load_bundle

        self.bundle = load_bundle(bundle_path)
        meta = self.bundle.meta
        outputs = [d.get("name") for d in meta.get("outputs", [])] or list(LABEL_TARGETS)
        if list(outputs) != list(LABEL_TARGETS):
            raise ArtifactError(f"outputs {outputs}; expected {list(LABEL_TARGETS)}", path=bundle_path,
                                field="outputs")
        self.own_velocity = self.bundle.needs_own_velocity  # the ego's velocity is an input too
        self.gating_radius_m = float(gating_radius_m)
        self.above_only = bool(above_only)
        self.min_height_m = float(min_height_m)
        self._row_index: dict[int, np.ndarray] = {}
        self._layers32: list[tuple[np.ndarray, np.ndarray]] | None = None

    def features(self, t_nodes_s: np.ndarray, own: np.ndarray | SharedPlan,
                 neighbours: list[SharedPlan]) -> tuple[np.ndarray, np.ndarray]:
        """``(features (K, n, n_in), gate (K, n))`` of ``K`` neighbours at the ``n`` nodes, in one batch (the
        network's inputs: the relative state, and the ego's velocity for the ``air`` inputs).

        ``own``: the ego's states at the nodes (n, 10), or its own shared plan (interpolated in the same batch).
        Each plan's states are linearly interpolated at the nodes and held before its first and after its
        last node (:meth:`SharedPlan.at`, to rounding), all plans gathered at once.
        """
        if isinstance(own, SharedPlan):
            x = self._states_at(t_nodes_s, [own, *neighbours])
            d = x[1:] - x[0]
            own_v = x[0, :, 3:6]
        else:
            d = self._states_at(t_nodes_s, neighbours)
            own_v = np.asarray(own, dtype=float)[:, 3:6]
            d -= np.asarray(own, dtype=float)[:, 0:6]
        if self.own_velocity:
            d = np.concatenate([d, np.broadcast_to(own_v, d.shape[:-1] + (3,))], axis=-1)
        gate = np.hypot(d[..., 0], d[..., 1]) <= self.gating_radius_m
        if self.above_only:
            gate &= d[..., 2] > self.min_height_m
        return d, gate

    def _states_at(self, t_nodes_s: np.ndarray, plans: list[SharedPlan]) -> np.ndarray:
        """Position and velocity (K, n, 6) of ``K`` shared plans at the nodes, gathered at once."""
        t = np.asarray(t_nodes_s, dtype=float)
        k = len(plans)
        timing = np.array([(p.t0_s, p.dt_s, len(p.states) - 1) for p in plans])  # (K, 3)
        last = timing[:, 2:3]
        width = max(int(last.max()) + 1, 2)
        try:
            states = np.stack([p.states[:, 0:6] for p in plans])  # (K, R, 6)
        except ValueError:  # plans of several lengths: the shorter padded with their last state (held anyway)
            states = np.empty((k, width, 6))
            for i, p in enumerate(plans):
                states[i, : len(p.states)] = p.states[:, 0:6]
                states[i, len(p.states):] = p.states[-1, 0:6]
        if states.shape[1] < 2:
            states = np.concatenate([states, states], axis=1)
        u = t - timing[:, 0:1]
        u /= timing[:, 1:2]
        np.clip(u, 0.0, last, out=u)  # (K, n) fractional node
        i0 = u.astype(np.intp)  # u >= 0: truncation is the floor
        np.minimum(i0, width - 2, out=i0)
        w = (u - i0)[..., None]
        kk = self._rows(k)
        g0 = states[kk, i0]
        x = states[kk, i0 + 1]
        x -= g0
        x *= w
        x += g0
        return x

    def _rows(self, k: int) -> np.ndarray:
        rows = self._row_index.get(k)
        if rows is None:
            rows = self._row_index[k] = np.arange(k)[:, None]
        return rows

    def sequence(self, t_nodes_s: np.ndarray, own: np.ndarray | SharedPlan,
                 neighbours: list[SharedPlan]) -> np.ndarray:
        """Force (N+1, 3) at ``t_nodes_s`` given the ego's states (N+1, 10) there (or its own shared plan)
        and the neighbours' plans.

        The sum over the neighbours of the network's force where each is gated, from one evaluation of the
        network on every gated (neighbour, node) row of the step.
        """
        n = len(t_nodes_s)
        if not neighbours:
            return np.zeros((n, 3))
        if len(neighbours) == 1:  # one neighbour: the plans exactly as SharedPlan.at interpolates them
            own_states = own.at(t_nodes_s) if isinstance(own, SharedPlan) else np.asarray(own, dtype=float)
            d = (neighbours[0].at(t_nodes_s)[:, 0:6] - own_states[:, 0:6])[None]
            if self.own_velocity:
                d = np.concatenate([d, own_states[None, :, 3:6]], axis=-1)
            gate = np.hypot(d[..., 0], d[..., 1]) <= self.gating_radius_m
            if self.above_only:
                gate &= d[..., 2] > self.min_height_m
        else:
            d, gate = self.features(t_nodes_s, own, neighbours)
        if not gate.any():
            return np.zeros((n, 3))
        forces = np.zeros(gate.shape + (3,))
        rows = d[gate]  # every gated (neighbour, node) row of the step, evaluated at once
        forces[gate] = self.bundle.predict(rows) if len(neighbours) == 1 else self._batch_network(rows)
        return forces.sum(axis=0)

    def _batch_network(self, x: np.ndarray) -> np.ndarray:
        """The network on the rows of several neighbours in float32 (half the memory traffic and time of
        float64 on a CPU; within 1e-6 N of the bundle's float64 evaluation at the forces it predicts)."""
        if self._layers32 is None:
            self._layers32 = [(np.ascontiguousarray(w.T, dtype=np.float32), np.asarray(b, dtype=np.float32))
                              for w, b in self.bundle.weights]
        z = self.bundle.network_features(x)
        h = z.astype(np.float32)
        for wt, b in self._layers32[:-1]:
            h = h @ wt
            h += b
            np.maximum(h, 0.0, out=h)
        wt, b = self._layers32[-1]
        f = (h @ wt + b).astype(np.float64)
        envelope = self.bundle.envelope  # the bound the bundle states, as Bundle.predict applies it
        return f if envelope is None else envelope.apply(z, f)
