"""Sharing predicted trajectories between vehicles' controllers.

Every controller publishes, after each solve, its N+1 predicted states
``[p, v, q]`` (world ENU) with the time of node 0 and the node spacing; the
others read the latest one of each neighbour. :class:`LocalBus` does this in
one process; :class:`UdpBus` sends the same record as one datagram to each
peer address, for controllers in different processes or on different machines.
Before a round, processes that each fly one vehicle announce themselves with a
:class:`Ready` record (where the vehicle stands, and when it proposes the round
to start; :mod:`ndp_cli.fly.peers`).
"""

from __future__ import annotations

import dataclasses
import socket
import struct

import numpy as np

from ndp_cli.errors import NdpError

MAGIC = b"NDPT"
_HEADER = struct.Struct("<4s16sddII")  # magic, name, t0_s, dt_s, rows, cols


@dataclasses.dataclass(frozen=True)
class SharedPlan:
    """A vehicle's predicted states: ``states[k]`` at ``t0_s + k dt_s``."""

    vehicle: str
    t0_s: float
    dt_s: float
    states: np.ndarray  # (N+1, 10)

    def at(self, t_s: np.ndarray) -> np.ndarray:
        """States at ``t_s`` (linear interpolation between nodes, held beyond the last)."""
        nodes = self.t0_s + self.dt_s * np.arange(len(self.states))
        t = np.clip(np.asarray(t_s, dtype=float), nodes[0], nodes[-1])
        return np.column_stack([np.interp(t, nodes, self.states[:, j]) for j in range(self.states.shape[1])])

    def encode(self) -> bytes:
        s = np.ascontiguousarray(self.states, dtype="<f8")
        name = self.vehicle.encode()[:16]
        return _HEADER.pack(MAGIC, name, self.t0_s, self.dt_s, s.shape[0], s.shape[1]) + s.tobytes()

    @classmethod
    def decode(cls, data: bytes) -> SharedPlan:
        if len(data) < _HEADER.size:
            raise ValueError("short datagram")
        magic, name, t0, dt, rows, cols = _HEADER.unpack_from(data)
        if magic != MAGIC or len(data) != _HEADER.size + 8 * rows * cols:
            raise ValueError("not a shared plan")
        states = np.frombuffer(data, dtype="<f8", offset=_HEADER.size).reshape(rows, cols).astype(float)
        return cls(name.rstrip(b"\0").decode(), float(t0), float(dt), states)


READY_MAGIC = b"NDPR"
_READY = struct.Struct("<4s16sid3d4d?")  # magic, name, round, start (s, wall clock), position, attitude, armed


@dataclasses.dataclass(frozen=True)
class Ready:
    """A vehicle's process is ready for round ``round``: it proposes to start it at ``start_wall_s`` (Unix time, s).

    ``position_W_m`` (ENU) and ``q_WB`` are where its vehicle stands, for the others' pre-arm separation check.
    """

    vehicle: str
    round: int
    start_wall_s: float
    position_W_m: np.ndarray
    q_WB: np.ndarray
    armed: bool = False

    def encode(self) -> bytes:
        return _READY.pack(READY_MAGIC, self.vehicle.encode()[:16], int(self.round), float(self.start_wall_s),
                           *np.asarray(self.position_W_m, float), *np.asarray(self.q_WB, float), bool(self.armed))

    @classmethod
    def decode(cls, data: bytes) -> Ready:
        if len(data) != _READY.size:
            raise ValueError("not a ready record")
        magic, name, rnd, start, *rest = _READY.unpack(data)
        if magic != READY_MAGIC:
            raise ValueError("not a ready record")
        return cls(name.rstrip(b"\0").decode(), int(rnd), float(start), np.array(rest[0:3]), np.array(rest[3:7]),
                   bool(rest[7]))


class LocalBus:
    """The latest plan of every vehicle, in one process."""

    def __init__(self) -> None:
        self._plans: dict[str, SharedPlan] = {}
        self.ready: dict[str, Ready] = {}  # the latest Ready of every peer

    def publish(self, plan: SharedPlan) -> None:
        self._plans[plan.vehicle] = plan

    def announce(self, ready: Ready) -> None:
        """Send this process's :class:`Ready` to the peers (in one process there are none)."""

    def latest(self, vehicle: str) -> SharedPlan | None:
        """The latest plan of ``vehicle`` (None before its first)."""
        self.poll()
        return self._plans.get(vehicle)

    def neighbours(self, ego: str) -> list[SharedPlan]:
        self.poll()
        return [p for name, p in sorted(self._plans.items()) if name != ego]

    def poll(self) -> int:
        return 0

    def close(self) -> None:
        pass


class UdpBus(LocalBus):
    """A :class:`LocalBus` whose plans also travel as UDP datagrams to and from peers.

    ``bind`` is ``host:port`` to listen on; ``peers`` are ``host:port`` addresses to send to.
    Malformed datagrams are counted and ignored.
    """

    def __init__(self, bind: str, peers: list[str]):
        super().__init__()
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        host, port = _address(bind)
        try:
            self.sock.bind((host, port))
        except OSError as exc:
            raise NdpError(f"cannot listen on {bind} ({exc.strerror})", field="bus") from exc
        self.sock.setblocking(False)
        self.peers = [_address(p) for p in peers]
        self.counters = {"sent": 0, "received": 0, "malformed": 0}

    @property
    def address(self) -> tuple[str, int]:
        return self.sock.getsockname()

    def publish(self, plan: SharedPlan) -> None:
        super().publish(plan)
        self._send(plan.encode())

    def announce(self, ready: Ready) -> None:
        self._send(ready.encode())

    def _send(self, data: bytes) -> None:
        for peer in self.peers:
            try:
                self.sock.sendto(data, peer)
                self.counters["sent"] += 1
            except OSError:
                pass

    def poll(self) -> int:
        n = 0
        while True:
            try:
                data = self.sock.recv(65535)
            except (BlockingIOError, InterruptedError):
                return n
            except OSError:
                return n
            if data[:4] == READY_MAGIC:
                try:
                    ready = Ready.decode(data)
                except (ValueError, UnicodeDecodeError):
                    self.counters["malformed"] += 1
                    continue
                current_ready = self.ready.get(ready.vehicle)
                if current_ready is None or ready.round >= current_ready.round:
                    self.ready[ready.vehicle] = ready
                continue
            try:
                plan = SharedPlan.decode(data)
            except (ValueError, UnicodeDecodeError):
                self.counters["malformed"] += 1
                continue
            current = self._plans.get(plan.vehicle)
            if current is None or plan.t0_s >= current.t0_s:
                self._plans[plan.vehicle] = plan
            self.counters["received"] += 1
            n += 1

    def close(self) -> None:
        self.sock.close()


def _address(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    try:
        return (host or "127.0.0.1", int(port))
    except ValueError:
        raise NdpError(f"expected host:port, got {text!r}", field="bus") from None
