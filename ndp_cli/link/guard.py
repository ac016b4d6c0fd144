"""The command guard: nothing non-finite or out of range is sent to a vehicle.

Every attitude-target setpoint a link is asked to send passes
:meth:`SetpointGuard.screen` first. A body-rate setpoint is sent as it is only
when its normalized thrust is a finite number in [0, 1] and each body rate
(FLU, rad/s) is finite and within ``max_body_rate_radps``; an attitude
setpoint needs a finite quaternion of unit norm and the same thrust. Anything
else is refused: the link sends the guard's safe hold instead — a level
attitude at the last finite heading with the hover throttle (the one the
controller last reported, else the last accepted thrust, else 0) — and the
guard counts the refusal and logs it on the ``ndp.link`` logger.

A position target (world ENU position, velocity and acceleration, yaw) is sent as it
is only when every value is finite, the speed is within ``max_speed_mps`` and the
acceleration within ``max_accel_mps2``; otherwise the guard's position hold goes out
instead: the last accepted position (else where the vehicle is), at rest, at the last
heading.
"""

from __future__ import annotations

import dataclasses
import logging
import math

import numpy as np

from ndp_cli.model.frames import quat_to_euler

DEFAULT_MAX_BODY_RATE_RADPS = 6.0  # the paper's Table III bound (NmpcOptions.rate_max_radps); fly sets its own
MAX_SPEED_MPS = 10.0  # position targets: the fastest velocity feed-forward sent
MAX_ACCEL_MPS2 = 20.0  # and the largest acceleration feed-forward
_TOLERANCE = 1e-6  # a solver's output on its bound may exceed it by rounding

log = logging.getLogger("ndp.link")


@dataclasses.dataclass(frozen=True)
class PositionTarget:
    """What a link sends as a position setpoint (world ENU, plan frame): p, v, a and yaw (ENU, rad)."""

    position_W_m: np.ndarray
    velocity_W_mps: np.ndarray
    accel_W_mps2: np.ndarray
    yaw_rad: float
    refused: str = ""  # why the requested target was replaced ("" when sent as asked)


@dataclasses.dataclass(frozen=True)
class Screened:
    """What a link sends: ``kind`` "rates" (body rates + thrust) or "attitude" (q_WB ENU/FLU + thrust)."""

    kind: str
    body_rate_B_radps: np.ndarray
    q_WB: np.ndarray
    thrust_normalized: float
    refused: str = ""  # why the requested setpoint was replaced ("" when sent as asked)


class SetpointGuard:
    def __init__(self, max_body_rate_radps: float = DEFAULT_MAX_BODY_RATE_RADPS, name: str = ""):
        if not (math.isfinite(max_body_rate_radps) and max_body_rate_radps > 0):
            raise ValueError(f"expected a finite max_body_rate_radps > 0, got {max_body_rate_radps}")
        self.max_body_rate_radps = float(max_body_rate_radps)
        self.name = name
        self.hover_throttle: float | None = None  # set by the controller: the throttle that holds the weight
        self.last_thrust = 0.0
        self._yaw_rad = 0.0
        self._heading_q: np.ndarray | None = None  # the latest attitude, its heading not yet taken out
        self.refused = 0
        self.last_reason = ""
        self.max_speed_mps = MAX_SPEED_MPS
        self.max_accel_mps2 = MAX_ACCEL_MPS2
        self.last_position_W_m: np.ndarray | None = None  # the last accepted position target

    # --- checks ---------------------------------------------------------------------------------
    def thrust_problem(self, thrust_normalized) -> str:
        try:
            t = float(thrust_normalized)
        except (TypeError, ValueError):
            return f"thrust {thrust_normalized!r} is not a number"
        if not math.isfinite(t):
            return f"thrust {t} is not finite"
        if not -_TOLERANCE <= t <= 1.0 + _TOLERANCE:
            return f"thrust {t:g} outside [0, 1]"
        return ""

    def rates_problem(self, body_rate_B_radps) -> str:
        r = np.asarray(body_rate_B_radps, dtype=float).reshape(-1)
        if r.shape != (3,):
            return f"body rates of shape {r.shape}, expected (3,)"
        if not np.all(np.isfinite(r)):
            return f"body rates {r.tolist()} not finite"
        limit = self.max_body_rate_radps * (1 + _TOLERANCE)
        if np.any(np.abs(r) > limit):
            return f"body rates {np.round(r, 3).tolist()} rad/s beyond {self.max_body_rate_radps:g} rad/s"
        return ""

    @staticmethod
    def attitude_problem(q_WB) -> str:
        q = np.asarray(q_WB, dtype=float).reshape(-1)
        if q.shape != (4,) or not np.all(np.isfinite(q)):
            return f"attitude {q.tolist()} not a finite quaternion"
        if abs(float(np.linalg.norm(q)) - 1.0) > 1e-3:
            return f"attitude of norm {float(np.linalg.norm(q)):.3g}, expected 1"
        return ""

    # --- screening ------------------------------------------------------------------------------
    def screen(self, body_rate_B_radps, thrust_normalized, q_now_WB=None, *, q_target_WB=None) -> Screened:
        """The setpoint to send for a body-rate request (or, with ``q_target_WB``, an attitude request).

        ``q_now_WB`` is the vehicle's latest attitude; only its heading is used, for the safe hold.
        """
        self._remember_heading(q_now_WB)
        thrust_reason = self.thrust_problem(thrust_normalized)
        if q_target_WB is None:
            reason = thrust_reason or self.rates_problem(body_rate_B_radps)
        else:
            reason = thrust_reason or self.attitude_problem(q_target_WB)
        if reason:
            return self._refuse(reason)
        thrust = min(max(float(thrust_normalized), 0.0), 1.0)
        self.last_thrust = thrust
        if q_target_WB is None:
            return Screened("rates", np.asarray(body_rate_B_radps, dtype=float).reshape(3).copy(), np.zeros(4), thrust)
        return Screened("attitude", np.zeros(3), np.asarray(q_target_WB, dtype=float).reshape(4).copy(), thrust)

    def position_problem(self, position_W_m, velocity_W_mps, accel_W_mps2, yaw_rad) -> str:
        for name, vec in (("position", position_W_m), ("velocity", velocity_W_mps), ("acceleration", accel_W_mps2)):
            x = np.asarray(vec, dtype=float).reshape(-1)
            if x.shape != (3,) or not np.all(np.isfinite(x)):
                return f"{name} {x.tolist()} not a finite 3-vector"
        try:
            if not math.isfinite(float(yaw_rad)):
                return f"yaw {yaw_rad} not finite"
        except (TypeError, ValueError):
            return f"yaw {yaw_rad!r} is not a number"
        speed = float(np.linalg.norm(velocity_W_mps))
        if speed > self.max_speed_mps:
            return f"speed {speed:.3g} m/s beyond {self.max_speed_mps:g} m/s"
        accel = float(np.linalg.norm(accel_W_mps2))
        if accel > self.max_accel_mps2:
            return f"acceleration {accel:.3g} m/s^2 beyond {self.max_accel_mps2:g} m/s^2"
        return ""

    def screen_position(self, position_W_m, velocity_W_mps, accel_W_mps2, yaw_rad,
                        position_now_W_m=None) -> PositionTarget:
        """The position target to send for a request (``position_now_W_m``: where the vehicle is, for the hold)."""
        reason = self.position_problem(position_W_m, velocity_W_mps, accel_W_mps2, yaw_rad)
        if not reason:
            p = np.asarray(position_W_m, dtype=float).reshape(3).copy()
            self.last_position_W_m, self.last_yaw_rad = p, float(yaw_rad)
            return PositionTarget(p, np.asarray(velocity_W_mps, float).reshape(3).copy(),
                                  np.asarray(accel_W_mps2, float).reshape(3).copy(), float(yaw_rad))
        self.refused += 1
        self.last_reason = reason
        log.warning("%s: position target refused (%s); holding position instead (%d refused so far)",
                    self.name or "vehicle", reason, self.refused)
        hold = self.last_position_W_m
        if hold is None:
            now = np.asarray(position_now_W_m if position_now_W_m is not None else np.full(3, np.nan), dtype=float)
            hold = now if now.shape == (3,) and np.all(np.isfinite(now)) else None
        if hold is None:  # nowhere finite to hold: no position target can go out
            raise ValueError(f"position target refused ({reason}) and no finite position to hold")
        return PositionTarget(hold.copy(), np.zeros(3), np.zeros(3), self.last_yaw_rad, reason)

    def safe_hold(self) -> Screened:
        """Level attitude at the last finite heading, hover throttle: always finite and in range."""
        h = self.hover_throttle
        thrust = h if (h is not None and math.isfinite(h) and 0.0 <= h <= 1.0) else self.last_thrust
        half = 0.5 * self.last_yaw_rad
        return Screened("attitude", np.zeros(3), np.array([math.cos(half), 0.0, 0.0, math.sin(half)]), float(thrust))

    def _refuse(self, reason: str) -> Screened:
        self.refused += 1
        self.last_reason = reason
        log.warning("%s: setpoint refused (%s); sending a level hold instead (%d refused so far)",
                    self.name or "vehicle", reason, self.refused)
        return dataclasses.replace(self.safe_hold(), refused=reason)

    @property
    def last_yaw_rad(self) -> float:
        """The heading (rad, ENU) of the last finite attitude or position target, for a level hold."""
        if self._heading_q is not None:  # taken out only when a hold needs it: the same yaw, not every setpoint
            q, self._heading_q = self._heading_q, None
            yaw = float(quat_to_euler(q / np.linalg.norm(q))[2])
            if math.isfinite(yaw):
                self._yaw_rad = yaw
        return self._yaw_rad

    @last_yaw_rad.setter
    def last_yaw_rad(self, yaw_rad: float) -> None:
        self._heading_q = None
        self._yaw_rad = yaw_rad

    def _remember_heading(self, q_WB) -> None:
        if q_WB is None:
            return
        q = np.asarray(q_WB, dtype=float).reshape(-1)
        if q.shape != (4,) or not all(math.isfinite(c) for c in q.tolist()) or float(np.linalg.norm(q)) < 0.5:
            return
        self._heading_q = q.copy()
