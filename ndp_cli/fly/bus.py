"""Sharing predicted trajectories between vehicles' controllers.

Every controller publishes, after each solve, its N+1 predicted states
``[p, v, q]`` (world ENU) with the time of node 0 and the node spacing; the
others read the latest one of each neighbour. :class:`LocalBus` does this in
one process; :class:`UdpBus` sends the same record as one datagram to each
peer address, for controllers in different processes or on different machines.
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


class LocalBus:
    """The latest plan of every vehicle, in one process."""

    def __init__(self) -> None:
        self._plans: dict[str, SharedPlan] = {}

    def publish(self, plan: SharedPlan) -> None:
        self._plans[plan.vehicle] = plan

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
        data = plan.encode()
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
