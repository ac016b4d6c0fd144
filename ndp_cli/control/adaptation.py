"""Online correction of the network's predicted force: a gain per axis, an offset and a drag term, bounded.

NDP-NMPC-adaptive gives the NMPC, at prediction node ``k`` (world ENU, N, per axis ``a``)::

    f_k,a = g_a * f_net,k,a + b_a + d_a * v_k,a

``f_net`` is the network's force from the neighbours' shared plans (as NDP-NMPC),
``v_k`` the ego's own predicted velocity (m/s). The gain ``g`` corrects the
network's scale (a downwash stronger or weaker than in the training air); the
offset ``b`` (N) and the linear drag ``d`` (N s/m) are a low-bandwidth residual
observer for what the network does not model (a mass or thrust-coefficient
error, the rotors' drag). In the manner of Neural-Fly's learned basis with
online linear coefficients, the coefficients ``theta_a = [g_a, b_a, d_a]`` are
estimated by a Kalman filter per axis on the measured residual force ``y_a``
(:class:`~ndp_cli.control.observer.ResidualForceMeter`, the labels' causal
estimate) with the regressor ``phi_a = [LP f_net,a, 1, LP v_a]``: the network's
node-0 force and the velocity pass the same Tustin low-pass as the measurement,
so both sides carry the same delay. The coefficients random-walk (``q``) and
start from the prior ``[1, 0, 0]``.

Bounds:

- every coefficient is clamped to its stated range (:class:`AdaptationOptions`);
- the gains are frozen (no update, no process noise, no correlation with the
  others) while no neighbour is in range (the network's node-0 force is zero):
  there is nothing to learn them from; the offset and drag adapt then, and are
  frozen in turn while a neighbour is in range (the network's error there is the
  gains' to take: an offset learned under a downwash would stay on after it);
- a gain held at its clamp for longer than ``clamp_timeout_s`` of adapting
  (a neighbour in range; the clock stops while it is frozen), or any estimate
  that is not finite, is a divergence: the coefficients return to the prior and
  the controller flies plain NDP-NMPC (gain 1, no offset, no drag) for
  ``fallback_hold_s``, then starts adapting again; each divergence is counted;
- :meth:`CoefficientAdapter.reset` (a failsafe or a hover command) returns to the prior.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ndp_cli.errors import InputDataError

STATE_OFF = "off"
STATE_ADAPTING = "adapting"  # a neighbour in range: the gains adapting (offset and drag frozen)
STATE_FROZEN = "frozen"  # no neighbour in range: gains frozen, offset and drag adapting
STATE_FALLBACK = "fallback"  # diverged: plain NDP-NMPC for a while
STATE_CODES = {STATE_OFF: 0, STATE_ADAPTING: 1, STATE_FROZEN: 2, STATE_FALLBACK: 3}


@dataclasses.dataclass(frozen=True)
class AdaptationOptions:
    """Ranges and rates of the adaptation (``ndp fly --adapt KEY=VALUE``); all per axis, world ENU."""

    gain_min: float = 0.5  # the vertical gain (z: the downwash itself)
    gain_max: float = 2.0
    # The lateral gains (x, y): the network's small horizontal force, which holds whatever the labels' horizontal
    # residual correlated with in the training flights (the ego's rotor drag among it, which the drag term here
    # models too): it may well be worth much less than the prediction says.
    lateral_gain_min: float = 0.0
    lateral_gain_max: float = 2.0
    gain_std: float = 0.25  # prior std of each gain (prior 1)
    # While a neighbour is in range. The downwash's error changes within one pass under a neighbour (about a
    # second): a narrow core or a wake that trails is under-predicted at one offset and over at the next, so the
    # gains must follow it within the pass, not settle on a mean over many. At this rate a gain's variance is
    # back at its prior after a few samples (the cap below): it tracks as fast as the measurement's noise allows.
    gain_random_walk_per_sqrt_s: float = 1.0
    offset_max_fraction: float = 0.3  # |b| <= this fraction of the weight
    offset_std_n: float = 1.0  # prior std (prior 0)
    offset_random_walk_n_per_sqrt_s: float = 0.05
    drag_max_nspm: float = 2.0  # |d| <= this (N per m/s)
    drag_std_nspm: float = 0.5  # prior std (prior 0)
    drag_random_walk_nspm_per_sqrt_s: float = 0.02
    measurement_std_n: float = 0.5  # std of the residual measurement
    clamp_timeout_s: float = 3.0  # a gain at its clamp longer than this is a divergence
    fallback_hold_s: float = 5.0  # plain NDP-NMPC this long after a divergence
    max_speed_mps: float = 5.0  # velocity regressor clipped to this (m/s)

    def __post_init__(self) -> None:
        def check(name: str, lo: float, hi: float, lo_open: bool = True) -> None:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise InputDataError(f"expected a number, got {v!r}", field=f"adaptation.{name}")
            ok = math.isfinite(v) and (v > lo if lo_open else v >= lo) and v <= hi
            if not ok:
                raise InputDataError(f"expected a number {'>' if lo_open else '>='} {lo:g} and <= {hi:g}, got {v!r}",
                                     field=f"adaptation.{name}")

        check("gain_min", 0.0, 1.0)
        check("gain_max", 1.0, 10.0, lo_open=False)
        if not self.gain_min < 1.0 < self.gain_max:
            raise InputDataError(f"expected gain_min < 1 < gain_max, got {self.gain_min} and {self.gain_max}",
                                 field="adaptation.gain_max")
        check("lateral_gain_min", 0.0, 1.0, lo_open=False)
        check("lateral_gain_max", 1.0, 10.0, lo_open=False)
        if not self.lateral_gain_min < 1.0 < self.lateral_gain_max:
            raise InputDataError(f"expected lateral_gain_min < 1 < lateral_gain_max, got {self.lateral_gain_min} and "
                                 f"{self.lateral_gain_max}", field="adaptation.lateral_gain_max")
        check("gain_std", 0.0, 5.0)
        check("gain_random_walk_per_sqrt_s", 0.0, 5.0, lo_open=False)
        check("offset_max_fraction", 0.0, 1.0, lo_open=False)
        check("offset_std_n", 0.0, 50.0)
        check("offset_random_walk_n_per_sqrt_s", 0.0, 50.0, lo_open=False)
        check("drag_max_nspm", 0.0, 20.0, lo_open=False)
        check("drag_std_nspm", 0.0, 20.0)
        check("drag_random_walk_nspm_per_sqrt_s", 0.0, 20.0, lo_open=False)
        check("measurement_std_n", 0.0, 100.0)
        check("clamp_timeout_s", 0.0, 600.0)
        check("fallback_hold_s", 0.0, 3600.0, lo_open=False)
        check("max_speed_mps", 0.0, 100.0)


def parse_overrides(items, cls, prefix: str) -> dict[str, float]:
    """``["key=value", ...]`` (the CLI's form) -> ``{key: float}`` for the fields of ``cls``; one-line errors."""
    fields = {f.name for f in dataclasses.fields(cls)}
    out: dict[str, float] = {}
    for item in items or ():
        key, sep, value = str(item).partition("=")
        key = key.strip()
        if not sep or not key:
            raise InputDataError(f"expected KEY=VALUE, got {item!r}", field=prefix)
        if key not in fields:
            raise InputDataError(f"unknown key (allowed: {sorted(fields)})", field=f"{prefix}.{key}")
        try:
            number = float(value)
        except ValueError:
            raise InputDataError(f"expected a number, got {value.strip()!r}", field=f"{prefix}.{key}") from None
        out[key] = number
    return out


def options_from(cls, overrides) -> object:
    """``cls(**overrides)`` with a one-line error for an unknown key (``overrides``: a mapping or None)."""
    overrides = dict(overrides or {})
    prefix = "adaptation" if cls is AdaptationOptions else "observer"
    fields = {f.name for f in dataclasses.fields(cls)}
    for key in sorted(overrides):
        if key not in fields:
            raise InputDataError(f"unknown key (allowed: {sorted(fields)})", field=f"{prefix}.{key}")
    return cls(**{k: float(v) for k, v in overrides.items()})


class CoefficientAdapter:
    """The coefficients ``g, b, d`` (3 axes each) and their Kalman filters; see the module doc."""

    def __init__(self, weight_n: float, sample_period_s: float, options: AdaptationOptions | None = None):
        self.options = opt = options or AdaptationOptions()
        self.T = float(sample_period_s)
        self.prior = np.array([1.0, 0.0, 0.0])
        b_max, d_max = opt.offset_max_fraction * weight_n, opt.drag_max_nspm
        # per axis (rows x, y, z) and coefficient (columns gain, offset, drag)
        self.lo = np.array([[opt.lateral_gain_min, -b_max, -d_max]] * 2 + [[opt.gain_min, -b_max, -d_max]])
        self.hi = np.array([[opt.lateral_gain_max, b_max, d_max]] * 2 + [[opt.gain_max, b_max, d_max]])
        self.P0 = np.diag([opt.gain_std**2, opt.offset_std_n**2, opt.drag_std_nspm**2])
        self.q = np.array([opt.gain_random_walk_per_sqrt_s**2, opt.offset_random_walk_n_per_sqrt_s**2,
                           opt.drag_random_walk_nspm_per_sqrt_s**2]) * self.T
        self.r = opt.measurement_std_n**2
        self._q, self._p0 = self.q.tolist(), np.diag(self.P0).tolist()
        self._lo, self._hi = self.lo.tolist(), self.hi.tolist()
        self.fallbacks = 0
        self.fallback_reasons: list[str] = []
        self._reset_state()

    def _reset_state(self) -> None:
        self.theta = np.tile(self.prior, (3, 1))  # rows: axes x, y, z; columns: gain, offset, drag
        self.P = np.tile(self.P0, (3, 1, 1))
        self.at_clamp_s = np.zeros(3)
        self.state = STATE_OFF
        self._fallback_left_s = 0.0

    def reset(self) -> None:
        """Back to the prior (a failsafe, a hover command); a running fallback ends too."""
        self._reset_state()

    @property
    def gain(self) -> np.ndarray:
        return self.theta[:, 0]

    @property
    def offset_n(self) -> np.ndarray:
        return self.theta[:, 1]

    @property
    def drag_nspm(self) -> np.ndarray:
        return self.theta[:, 2]

    @property
    def correcting(self) -> bool:
        """Whether :meth:`force` uses the coefficients (not during a fallback)."""
        return self.state != STATE_FALLBACK

    def update(self, measured_n: np.ndarray | None, net_lp_n: np.ndarray, v_lp_mps: np.ndarray,
               neighbour_in_range: bool) -> str:
        """One control sample: predict, correct with the measurement (when there is one), check the bounds.

        Per axis a 3-state Kalman filter; in plain floats (three 3 x 3 filters cost less so than as arrays).
        """
        if self.state == STATE_FALLBACK:
            self._fallback_left_s -= self.T
            if self._fallback_left_s > 1e-12:
                return self.state
            self._reset_state()
        # What cannot be learned here is frozen (no process noise, no correlation with what moves): the gains
        # while no neighbour is in range; the residual terms while one is (the network's error there is the
        # gains' to take: an offset learned under a downwash would stay on after it). A variance grows by the
        # random walk only up to its prior (an unexcited coefficient does not become arbitrarily loose).
        mv, fr = ((0,), (1, 2)) if neighbour_in_range else ((1, 2), (0,))
        q, p0, r = self._q, self._p0, self.r
        lo, hi = self._lo, self._hi  # per axis
        vmax = self.options.max_speed_mps
        thetas, covs = self.theta.tolist(), self.P.tolist()
        measured = None if measured_n is None else measured_n.tolist()
        net, vel = net_lp_n.tolist(), v_lp_mps.tolist()
        for a in range(3):
            th, P = thetas[a], covs[a]
            for i in mv:
                for j in fr:
                    P[i][j] = P[j][i] = 0.0
                if P[i][i] < p0[i]:
                    P[i][i] += q[i]
            if measured is not None:
                phi = [net[a], 1.0, min(max(vel[a], -vmax), vmax)]
                innovation = measured[a] - (phi[0] * th[0] + phi[1] * th[1] + phi[2] * th[2])  # the whole model
                for j in fr:  # but only what moves is corrected
                    phi[j] = 0.0
                Pphi = [P[k][0] * phi[0] + P[k][1] * phi[1] + P[k][2] * phi[2] for k in range(3)]
                S = phi[0] * Pphi[0] + phi[1] * Pphi[1] + phi[2] * Pphi[2] + r
                K = [Pphi[0] / S, Pphi[1] / S, Pphi[2] / S]
                for k in range(3):
                    th[k] += K[k] * innovation
                    row = P[k]
                    for m in range(3):
                        row[m] -= K[k] * Pphi[m]
            lo_a, hi_a = lo[a], hi[a]
            for k in range(3):
                th[k] = min(max(th[k], lo_a[k]), hi_a[k])
        self.theta[:] = thetas
        self.P[:] = covs
        if not math.isfinite(sum(map(sum, thetas)) + sum(sum(map(sum, c)) for c in covs)):
            return self._diverge("a non-finite estimate")
        g = [t[0] for t in thetas]
        clamped = [g[a] <= lo[a][0] + 1e-9 or g[a] >= hi[a][0] - 1e-9 for a in range(3)]
        if any(clamped) or self.at_clamp_s.any():
            # time at the clamp while the gain adapts (a frozen gain is not pushed against its bound)
            self.at_clamp_s = np.where(clamped, self.at_clamp_s + (self.T if neighbour_in_range else 0.0), 0.0)
            if (self.at_clamp_s > self.options.clamp_timeout_s).any():
                axis = "xyz"[int(np.argmax(self.at_clamp_s))]
                return self._diverge(f"gain {axis} at its clamp for more than {self.options.clamp_timeout_s:g} s")
        self.state = STATE_ADAPTING if neighbour_in_range else STATE_FROZEN
        return self.state

    def _diverge(self, reason: str) -> str:
        self._reset_state()
        self.state = STATE_FALLBACK
        self._fallback_left_s = self.options.fallback_hold_s
        self.fallbacks += 1
        self.fallback_reasons.append(reason)
        return self.state

    def force(self, net_n: np.ndarray, v_mps: np.ndarray) -> np.ndarray:
        """The corrected force sequence (n, 3) from the network's (n, 3) and the own velocities (n, 3)."""
        if not self.correcting:
            return net_n
        vmax = self.options.max_speed_mps
        v = np.minimum(np.maximum(v_mps, -vmax), vmax)
        out = net_n * self.theta[:, 0] + self.theta[:, 1] + v * self.theta[:, 2]
        return out if math.isfinite(float(out.sum())) else net_n
