"""Sharing predicted trajectories between vehicles' controllers.

Every controller publishes, after each solve, its N+1 predicted states
``[p, v, q]`` (world ENU) with the time of node 0 and the node spacing; the
others read the latest one of each neighbour. :class:`LocalBus` does this in
one process; :class:`UdpBus` sends the same record as one datagram to each
peer address, for controllers in different processes or on different machines.
Before a round, processes that each fly one vehicle announce themselves with a
Ready record (where the vehicle stands, and when it proposes the round to start;
:mod:`ndp_cli.fly.peers`); both records and their layout are :mod:`ndp_cli.fly.bus_records`.
On the network every datagram is authenticated with a key shared by the flying
processes, numbered against replay (:mod:`ndp_cli.fly.bus_auth`), and every record
is checked before it is used (:mod:`ndp_cli.fly.bus_checks`); one that fails is
dropped and counted.
"""

from __future__ import annotations

import dataclasses
import socket
import threading

import numpy as np

from ndp_cli.errors import NdpError
from ndp_cli.fly import bus_auth
from ndp_cli.fly.bus_checks import RecordChecks
from ndp_cli.fly.bus_records import Ready, SharedPlan

MAX_DATAGRAMS_PER_POLL = 256  # read per poll at most (a flood cannot hold the control loop)
MAX_PENDING_REFUSALS = 1024  # refusals kept for take_refusals between two calls (all are counted)


@dataclasses.dataclass(frozen=True)
class Refusal:
    """A record the bus dropped: the vehicle it claimed to come from ("?" when unauthenticated), why."""

    sender: str
    kind: str  # the check that refused it (bus_auth, bus_checks: "unauthenticated", "replay", "t0", ...)
    reason: str


class LocalBus:
    """The latest plan of every vehicle, in one process (its own controllers' plans: nothing to check)."""

    def __init__(self) -> None:
        self._plans: dict[str, SharedPlan] = {}
        self.ready: dict[str, Ready] = {}  # the latest Ready of every peer
        self.refused: dict[tuple[str, str], int] = {}  # (sender, kind) -> records dropped
        self.last_refusal: dict[str, str] = {}

    def publish(self, plan: SharedPlan) -> None:
        self._plans[plan.vehicle] = plan

    def announce(self, ready: Ready) -> None:
        """Send this process's :class:`Ready` to the peers (in one process there are none)."""

    def latest(self, vehicle: str) -> SharedPlan | None:
        """The latest plan of ``vehicle`` taken so far (None before its first; :meth:`poll` takes new ones)."""
        return self._plans.get(vehicle)

    def neighbours(self, ego: str) -> list[SharedPlan]:
        """Every other vehicle's latest plan taken so far."""
        return [p for name, p in sorted(self._plans.items()) if name != ego]

    def poll(self, now_s: float | None = None) -> int:
        """Take what arrived (``now_s``: the round's clock, s); how many plans were taken."""
        return 0

    def take_refusals(self) -> list[Refusal]:
        """The records dropped since the last call."""
        return []

    def close(self) -> None:
        pass


class UdpBus(LocalBus):
    """A :class:`LocalBus` whose records also travel as authenticated UDP datagrams to and from peers.

    ``bind`` is ``host:port`` to listen on; ``peers`` are ``host:port`` addresses to send to; ``key`` is the
    key shared by the flying processes (:func:`~ndp_cli.fly.bus_auth.read_key`); ``checks`` what a
    neighbour's records must satisfy (:class:`~ndp_cli.fly.bus_checks.RecordChecks`). Every datagram
    travels in an envelope (:mod:`ndp_cli.fly.bus_auth`) with this bus's session and the next sequence.
    A vehicle's name belongs to the session whose Ready was taken first; its plans are taken only from
    that session, only after that Ready, and only while :meth:`poll` is given the round's clock. Every
    datagram that fails is dropped and counted per (sender, kind) in :attr:`refused` (the sender "?"
    when it is not an authenticated vehicle of the plan), and listed for :meth:`take_refusals`; none
    raises. At most :data:`MAX_DATAGRAMS_PER_POLL` are read per poll, so a flood cannot hold the loop.
    """

    def __init__(self, bind: str, peers: list[str], key: bytes, checks: RecordChecks):
        super().__init__()
        if len(key) < bus_auth.KEY_MIN_BYTES:
            raise NdpError(f"a bus key of at least {bus_auth.KEY_MIN_BYTES} bytes; {bus_auth.MAKE_KEY_HINT}",
                           field="bus_key")
        self.key, self.checks = bytes(key), checks
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        host, port = _address(bind)
        try:
            self.sock.bind((host, port))
        except OSError as exc:
            self.sock.close()
            raise NdpError(f"cannot listen on {bind} ({exc.strerror})", field="bus") from exc
        self.sock.setblocking(False)
        self.peers = [_address(p) for p in peers]
        self.session = bus_auth.new_session()
        self._sequence = 0
        self._send_lock = threading.Lock()  # the Ready announcer runs in its own thread
        self._owner: dict[str, bytes] = {}  # vehicle -> the session that announced it
        self._last_sequence: dict[bytes, int] = {}  # session -> the last sequence taken from it
        self.counters = {"sent": 0, "received": 0, "refused": 0}
        self.refused: dict[tuple[str, str], int] = {}
        self.last_refusal: dict[str, str] = {}  # sender -> why its last record was refused
        self._refusals: list[Refusal] = []

    @property
    def address(self) -> tuple[str, int]:
        return self.sock.getsockname()

    def publish(self, plan: SharedPlan) -> None:
        super().publish(plan)
        self._send(bus_auth.KIND_PLAN, plan.vehicle, self._above_floor(plan).encode())

    def _above_floor(self, plan: SharedPlan) -> SharedPlan:
        """The plan as sent: no node below the room's floor. While its rotors spin up on the ground, a vehicle's
        NMPC (whose model has no floor) predicts it sinking through the floor, and an autopilot's height estimate
        at rest may read tenths of a metre low; the peers would refuse such a plan as outside the room and fly
        without it. The floor holds the vehicle, so the nodes are put on it. In flight nothing changes."""
        floor_m = float(self.checks.room_min_m[2])
        z = plan.states[:, 2]
        if not z.min() < floor_m:
            return plan
        states = plan.states.copy()
        np.maximum(z, floor_m, out=states[:, 2])
        return dataclasses.replace(plan, states=states)

    def announce(self, ready: Ready) -> None:
        self._send(bus_auth.KIND_READY, ready.vehicle, ready.encode())

    def _send(self, kind: int, sender: str, record: bytes) -> None:
        with self._send_lock:
            self._sequence += 1
            data = bus_auth.seal(self.key, kind, sender, self.session, self._sequence, record)
            for peer in self.peers:
                try:
                    self.sock.sendto(data, peer)
                    self.counters["sent"] += 1
                except OSError:
                    pass

    def poll(self, now_s: float | None = None) -> int:
        """Read the datagrams waiting; ``now_s``: the round's clock (s), without which no plan is taken."""
        n = 0
        for _ in range(MAX_DATAGRAMS_PER_POLL):
            try:
                data = self.sock.recv(65535)
            except (BlockingIOError, InterruptedError):
                return n
            except OSError:
                return n
            try:
                n += self._take(data, now_s)
            except Exception as exc:  # noqa: BLE001 - no datagram raises into the control loop
                self._refuse("?", "malformed", f"{type(exc).__name__}: {exc}")
        return n

    def _take(self, data: bytes, now_s: float | None) -> int:
        """1 when ``data`` was a plan taken, 0 otherwise (refusals recorded)."""
        try:
            env = bus_auth.open_envelope(self.key, data)
        except bus_auth.WireError as exc:
            self._refuse("?", exc.kind, str(exc))
            return 0
        who = env.sender if env.sender in self.checks.vehicles else "?"
        owner = self._owner.get(env.sender)
        if owner is not None and owner != env.session:
            self._refuse(who, "session", f"{env.sender} is spoken for by another process")
            return 0
        last = self._last_sequence.get(env.session)
        if last is not None and env.sequence <= last:
            self._refuse(who, "replay", f"sequence {env.sequence} after {last} (a replayed datagram)")
            return 0
        self._last_sequence[env.session] = env.sequence
        record = self._decoded(env, who)
        if isinstance(record, Ready):
            self._take_ready(record, env, who)
        elif record is not None:
            return self._take_plan(record, env, who, now_s)
        return 0

    def _decoded(self, env: bus_auth.Envelope, who: str) -> Ready | SharedPlan | None:
        """The envelope's record when it decodes and names its sender as its vehicle; None (refused) otherwise."""
        kind, what = (Ready, "Ready") if env.kind == bus_auth.KIND_READY else (SharedPlan, "plan")
        try:
            record = kind.decode(env.record)
        except (ValueError, UnicodeDecodeError) as exc:
            self._refuse(who, "malformed", f"a {what} that does not decode ({exc})")
            return None
        if record.vehicle != env.sender:
            self._refuse(who, "sender", f"a {what} of {record.vehicle!r} sent as {env.sender!r}")
            return None
        return record

    def _take_ready(self, ready: Ready, env: bus_auth.Envelope, who: str) -> None:
        kind, why = self.checks.ready_problem(ready)
        if kind:
            self._refuse(who, kind, "Ready: " + why)
            return
        self._owner.setdefault(env.sender, env.session)
        self.ready[env.sender] = ready

    def _take_plan(self, plan: SharedPlan, env: bus_auth.Envelope, who: str, now_s: float | None) -> int:
        if env.sender not in self._owner and not self.checks.sender_problem(env.sender):
            self._refuse(who, "ready", f"a plan of {env.sender} before its Ready")
            return 0
        if now_s is None:
            self._refuse(who, "t0", "a plan before this process's round started")
            return 0
        previous = self._plans.get(env.sender) if env.sender in self._owner else None
        kind, why = self.checks.plan_problem(plan, now_s, self.ready.get(env.sender), previous)
        if kind:
            self._refuse(who, kind, why)
            return 0
        self._plans[env.sender] = plan
        self.counters["received"] += 1
        return 1

    def _refuse(self, sender: str, kind: str, why: str) -> None:
        self.counters["refused"] += 1
        self.refused[(sender, kind)] = self.refused.get((sender, kind), 0) + 1
        self.last_refusal[sender] = why
        if len(self._refusals) < MAX_PENDING_REFUSALS:
            self._refusals.append(Refusal(sender, kind, why))

    def take_refusals(self) -> list[Refusal]:
        out, self._refusals = self._refusals, []
        return out

    def close(self) -> None:
        self.sock.close()


def _address(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    try:
        return (host or "127.0.0.1", int(port))
    except ValueError:
        raise NdpError(f"expected host:port, got {text!r}", field="bus") from None
