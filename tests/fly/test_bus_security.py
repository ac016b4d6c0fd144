"""A hostile peer on the swarm bus: spoofed, replayed, malformed, time-shifted and implausible datagrams.

Two receivers for uav0 hear the same honest uav1 process (its Ready, then its plans every 20 ms); one of
them also gets a hostile datagram just before uav0's controller steps. The commands of the two steps must
be the same bit for bit, and the datagram refused for the stated reason. Where the hostile plan would have
changed the command had it been taken, that is checked too, so that a case cannot pass by saying nothing.
"""

from __future__ import annotations

import dataclasses
import json
import socket
import struct
import time
from collections.abc import Callable

import numpy as np
import pytest

from ndp_cli.errors import NdpError
from ndp_cli.fly import bus_auth
from ndp_cli.fly.bus import UdpBus
from ndp_cli.fly.bus_checks import RecordChecks, max_acceleration_mps2
from ndp_cli.fly.bus_records import Ready, SharedPlan
from ndp_cli.fly.controller import ControllerOptions, VehicleController
from ndp_cli.fly.peers import PeerWatch, Rendezvous, reference_plan
from ndp_cli.fly.predict import DownwashPredictor
from ndp_cli.model.bundle import write_bundle
from ndp_cli.model.vehicle import load_vehicle
from ndp_cli.plan.files import load_plan
from ndp_cli.plan.path import FlightPath
from ndp_cli.tables import LABEL_FEATURES, LABEL_TARGETS
from tests.fly.conftest import SHORT_PLAN

KEY = bytes(range(101, 133))
OTHER_KEY = bytes(range(1, 33))
NAMES = ["uav0", "uav1"]
UAV1_START = np.array([-1.6, 0.0, 0.0])
FLYING_T_S = 2.02  # uav1 0.6 m above and 0.8 m beside uav0: inside its gating radius
ANNOUNCED_T_S = 0.1  # uav1 announced, no plan of it yet
TIMEOUT_S = 0.06  # three control periods at 50 Hz


@pytest.fixture(scope="module")
def plan(tmp_path_factory):
    path = tmp_path_factory.mktemp("plan") / "short.toml"
    path.write_text(SHORT_PLAN)
    return load_plan(path)


@pytest.fixture(scope="module")
def predictor(tmp_path_factory):
    """A network whose force depends on where the neighbour is (so a phantom neighbour would show)."""
    rng = np.random.default_rng(11)
    sizes = [6, 16, 3]
    weights = [(rng.normal(0, 0.4, (o, i)), rng.normal(0, 0.1, o)) for i, o in zip(sizes[:-1], sizes[1:], strict=True)]
    meta = {"sizes": sizes, "activation": "relu", "gamma": 0.0, "inputs": [{"name": n} for n in LABEL_FEATURES],
            "outputs": [{"name": n} for n in LABEL_TARGETS]}
    return DownwashPredictor(write_bundle(tmp_path_factory.mktemp("bundle") / "b", weights, meta))


def _controller(plan, name, predictor=None):
    options = ControllerOptions(controller="ndp-nmpc" if predictor else "nmpc", control_rate_hz=plan.control_rate_hz)
    v = next(v for v in plan.vehicles if v.name == name)
    return VehicleController(name, load_vehicle(None), FlightPath(plan, v), options, predictor)


def _wait(condition: Callable[[], bool], timeout_s: float = 2.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.001)
    return True


class Scene:
    """Receivers ``a`` (honest datagrams only) and ``b`` (and the hostile one) for uav0; uav1's honest process."""

    def __init__(self, plan, predictor, t_step_s: float):
        self.plan, self.predictor, self.t_s = plan, predictor, t_step_s
        rx_checks = RecordChecks.for_flight(plan, ["uav0"], 1)
        self.a = UdpBus("127.0.0.1:0", [], KEY, rx_checks)
        self.b = UdpBus("127.0.0.1:0", [], KEY, rx_checks)
        self.capture = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.capture.bind(("127.0.0.1", 0))
        self.capture.settimeout(2.0)
        to = [f"127.0.0.1:{s.getsockname()[1]}" for s in (self.a.sock, self.b.sock, self.capture)]
        self.peer = UdpBus("127.0.0.1:0", to, KEY, RecordChecks.for_flight(plan, ["uav1"], 1))
        self.attacker = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.captured: list[bytes] = []
        self.uav1 = _controller(plan, "uav1")
        self.honest: SharedPlan | None = None

    def close(self) -> None:
        for bus in (self.a, self.b, self.peer):
            bus.close()
        self.capture.close()
        self.attacker.close()

    def _deliver(self, send: Callable[[], None], now_s: float | None) -> None:
        before = [bus.counters["received"] + bus.counters["refused"] + len(bus.ready) for bus in (self.a, self.b)]
        send()
        self.captured.append(self.capture.recv(65535))
        for bus, n in zip((self.a, self.b), before, strict=True):
            assert _wait(lambda bus=bus, n=n: (bus.poll(now_s), bus.counters["received"] + bus.counters["refused"]
                                               + len(bus.ready))[1] > n)

    def fly_honest(self, until_s: float) -> None:
        """uav1's Ready at its start, then its plans (the reference from t = 0) every 20 ms up to ``until_s``."""
        ready = Ready("uav1", 1, time.time() + 1.0, UAV1_START, np.array([1.0, 0.0, 0.0, 0.0]))
        self._deliver(lambda: self.peer.announce(ready), None)
        for k in range(int(round(until_s / 0.02)) + 1):
            self.honest = reference_plan(self.uav1, 0.02 * k)
            self._deliver(lambda: self.peer.publish(self.honest), 0.02 * k + 0.005)
        assert self.a.refused == {} and self.b.refused == {}

    def next_plan(self, states=None, t0_s=None, dt_s=None, vehicle="uav1") -> SharedPlan:
        """uav1's next honest plan (at the step), changed as given."""
        base = reference_plan(self.uav1, self.t_s)
        return SharedPlan(vehicle, base.t0_s if t0_s is None else t0_s, base.dt_s if dt_s is None else dt_s,
                          base.states.copy() if states is None else states)

    def seal(self, record: bytes, kind=bus_auth.KIND_PLAN, sender="uav1", key=KEY, session=None) -> bytes:
        """``record`` sealed as the honest process would seal its next datagram (or as told)."""
        self.peer._sequence += 1
        return bus_auth.seal(key, kind, sender, self.peer.session if session is None else session,
                             self.peer._sequence, record)

    def step(self, hostile: bytes | None):
        """uav0's command at the step from receiver a, and from receiver b after ``hostile``."""
        before = dict(self.b.refused)
        if hostile is not None:
            self.attacker.sendto(hostile, self.b.address)
            assert _wait(lambda: (self.b.poll(self.t_s), self.b.counters["refused"] + self.b.counters["received"])[1]
                         > sum(before.values()) + self.a.counters["received"])
        commands = []
        for bus in (self.a, self.b):
            watch = PeerWatch(bus, NAMES, TIMEOUT_S)
            neighbours = watch.neighbours("uav0", self.t_s)
            commands.append((neighbours, self.command(neighbours)))
        new = {k: n - before.get(k, 0) for k, n in self.b.refused.items() if n != before.get(k, 0)}
        return commands[0], commands[1], new

    def command(self, neighbours):
        ctl = _controller(self.plan, "uav0", self.predictor)
        x = ctl.server.reference(self.t_s).states[0].copy()
        return ctl.step(self.t_s, x, neighbours, None, True)


def _same(c1, c2) -> None:
    for field in ("rate_B_radps", "f_d_W_n"):
        assert np.array_equal(getattr(c1, field), getattr(c2, field)), field
    assert c1.thrust_n == c2.thrust_n and c1.thrust_normalized == c2.thrust_normalized


# ------------------------------------------------------------------------------------------- hostile cases

def _states(scene, change: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
    return change(scene.next_plan().states.copy())


def _phantom_above_uav0(scene) -> SharedPlan:
    """A plan 0.6 m above uav0's own path (the issue's phantom neighbour)."""
    own = _controller(scene.plan, "uav0").server.reference(scene.t_s).states
    states = own.copy()
    states[:, 2] += 0.6
    return scene.next_plan(states=states)


def _with(column_slice, node, value):
    def change(x):
        x[node, column_slice] = value
        return x
    return change


def _plan_record(scene, **changes) -> tuple[bytes, SharedPlan]:
    p = scene.next_plan(**changes)
    return scene.seal(p.encode()), p


def _raw_plan(name: bytes, t0: float, dt: float, rows: int, cols: int, payload: bytes) -> bytes:
    return struct.pack("<4s16sddII", b"NDPT", name, t0, dt, rows, cols) + payload


def _flip_last_bit(data: bytes) -> bytes:
    return data[:-1] + bytes([data[-1] ^ 1])


def _reversion(data: bytes, version: int, key=KEY) -> bytes:
    body = bytearray(data[:-bus_auth.TAG_BYTES])
    body[4] = version
    import hashlib
    import hmac

    return bytes(body) + hmac.digest(key, bytes(body), hashlib.sha256)


@dataclasses.dataclass(frozen=True)
class Case:
    name: str
    build: Callable  # scene -> (datagram, the hostile plan had it been taken, or None)
    kind: str  # the check that must refuse it
    sender: str = "uav1"  # whom the refusal is counted against ("?": not an authenticated vehicle of the plan)
    scenario: str = "flying"  # or "announced"
    matters: bool = False  # taken, the hostile plan would have changed the command


def _sealed(change=None, **kw):
    def build(scene):
        if change is not None:
            kw["states"] = _states(scene, change)
        return _plan_record(scene, **kw)
    return build


CASES = [
    # spoofed: no key, the wrong key, a broken tag, an altered record
    Case("no envelope (the record alone)", lambda s: (_phantom_above_uav0(s).encode(), _phantom_above_uav0(s)),
         "unauthenticated", "?", matters=True),
    Case("wrong key", lambda s: (s.seal(_phantom_above_uav0(s).encode(), key=OTHER_KEY), _phantom_above_uav0(s)),
         "unauthenticated", "?", matters=True),
    Case("tag cut off", lambda s: (s.seal(s.next_plan().encode())[:-bus_auth.TAG_BYTES], None), "unauthenticated",
         "?"),
    Case("tag one byte short", lambda s: (s.seal(s.next_plan().encode())[:-1], None), "unauthenticated", "?"),
    Case("tag bit flipped", lambda s: (_flip_last_bit(s.seal(s.next_plan().encode())), None), "unauthenticated",
         "?"),
    Case("record altered after sealing", lambda s: (
        (lambda d, p: d[:bus_auth.HEADER_BYTES] + p.encode() + d[-bus_auth.TAG_BYTES:])(
            s.seal(s.next_plan().encode()), _phantom_above_uav0(s)), _phantom_above_uav0(s)),
         "unauthenticated", "?", matters=True),
    Case("empty datagram", lambda s: (b"", None), "unauthenticated", "?"),
    Case("random bytes", lambda s: (np.random.default_rng(5).bytes(1500), None), "unauthenticated", "?"),
    Case("header only", lambda s: (s.seal(b"")[:bus_auth.HEADER_BYTES], None), "unauthenticated", "?"),
    Case("another process with the key speaks for uav1",
         lambda s: (s.seal(_phantom_above_uav0(s).encode(), session=b"intruder"), _phantom_above_uav0(s)),
         "session", matters=True),
    # replayed
    Case("replay of the last honest plan", lambda s: (s.captured[-1], None), "replay"),
    Case("replay of an early honest plan", lambda s: (s.captured[26], SharedPlan.decode(
        bus_auth.open_envelope(KEY, s.captured[26]).record)), "replay", matters=True),
    Case("replay of the Ready", lambda s: (s.captured[0], None), "replay"),
    # who speaks
    Case("speaks for the receiver's own vehicle", lambda s: (
        s.seal(s.next_plan(vehicle="uav0").encode(), sender="uav0"), None), "sender", "uav0"),
    Case("a vehicle not in the plan", lambda s: (
        s.seal(s.next_plan(vehicle="uav9").encode(), sender="uav9"), None), "sender", "?"),
    Case("uav1's envelope around another vehicle's plan", lambda s: (
        s.seal(s.next_plan(vehicle="uav0").encode()), None), "sender"),
    # other wire versions and kinds
    Case("wire version 2", lambda s: (_reversion(s.seal(_phantom_above_uav0(s).encode()), 2), _phantom_above_uav0(s)),
         "version", "?", matters=True),
    Case("wire version 0", lambda s: (_reversion(s.seal(s.next_plan().encode()), 0), None), "version", "?"),
    Case("unknown record kind", lambda s: (s.seal(s.next_plan().encode(), kind=7), None), "malformed", "?"),
    # malformed records from the authenticated process
    Case("3 state columns", _sealed(lambda x: x[:, :3].copy()), "shape"),
    Case("0 rows", _sealed(lambda x: x[:0].copy()), "shape"),
    Case("1 row", _sealed(lambda x: x[:1].copy()), "shape"),
    Case("22 rows", _sealed(lambda x: np.vstack([x, x[-1:]])), "shape"),
    Case("11 columns", _sealed(lambda x: np.hstack([x, x[:, :1]])), "shape"),
    Case("rows and columns that the bytes do not fill", lambda s: (s.seal(
        _raw_plan(b"uav1", s.t_s, 0.1, 21, 10, b"\0" * 8 * 200)), None), "malformed"),
    Case("a name that is not UTF-8", lambda s: (s.seal(
        _raw_plan(b"\xff\xfeuav1", s.t_s, 0.1, 21, 10, s.next_plan().states.astype("<f8").tobytes())), None),
         "malformed"),
    Case("NaN position", _sealed(_with(slice(0, 3), 5, np.nan)), "non-finite"),
    Case("infinite velocity", _sealed(_with(slice(3, 6), 0, np.inf)), "non-finite"),
    Case("NaN t0", _sealed(t0_s=np.nan), "non-finite"),
    Case("NaN dt", _sealed(dt_s=np.nan), "non-finite"),
    Case("dt 0", _sealed(dt_s=0.0), "dt"),
    Case("dt negative", _sealed(dt_s=-0.1), "dt"),
    Case("dt 10 s", _sealed(dt_s=10.0), "dt"),
    Case("zero quaternion", _sealed(_with(slice(6, 10), 3, 0.0)), "quaternion"),
    Case("quaternion of norm 2", _sealed(_with(slice(6, 10), 0, [2.0, 0.0, 0.0, 0.0])), "quaternion"),
    # time-shifted
    Case("t0 1e300", lambda s: _plan_record(s, t0_s=1e300), "t0", matters=True),
    Case("t0 -1e300", lambda s: _plan_record(s, t0_s=-1e300), "t0", matters=True),
    Case("t0 100 s in the past", lambda s: _plan_record(s, t0_s=s.t_s - 100.0), "t0", matters=True),
    Case("t0 5 s ahead", lambda s: _plan_record(s, t0_s=s.t_s + 5.0), "t0", matters=True),
    Case("t0 before the sender's previous plan", lambda s: _plan_record(s, t0_s=s.t_s - 0.5), "t0", matters=True),
    # implausible
    Case("a jump of 50 m up", _sealed(lambda x: x + np.r_[0, 0, 50.0, np.zeros(7)]), "room", matters=True),
    Case("a jump of 50 m along x", _sealed(lambda x: x + np.r_[50.0, np.zeros(9)]), "room", matters=True),
    Case("x = 8.4 m in a room that ends at 3.5 m", _sealed(_with(0, slice(None), 8.4)), "room", matters=True),
    Case("under the floor", _sealed(_with(2, slice(None), -1.0)), "room", matters=True),
    Case("a jump of 1.5 m inside the room", _sealed(lambda x: x + np.r_[1.5, np.zeros(9)]), "jump", matters=True),
    Case("0.6 m above uav0 after uav1's plans beside it", lambda s: (s.seal(_phantom_above_uav0(s).encode()),
                                                                    _phantom_above_uav0(s)), "jump", matters=True),
    Case("0.6 m above uav0, contradicting uav1's Ready", lambda s: (s.seal(_phantom_above_uav0(s).encode()),
                                                                   _phantom_above_uav0(s)),
         "ready", scenario="announced", matters=True),
    Case("20 m/s", _sealed(lambda x: x + np.r_[0, 0, 0, 20.0, 0, 0, 0, 0, 0, 0]), "speed"),
    Case("one node 3 m away from the next", _sealed(lambda x: x + np.outer(np.arange(21) == 7,
                                                                          np.r_[3.0, np.zeros(9)])), "speed"),
    Case("velocities that flip 8 m/s each node", _sealed(
        lambda x: x + np.outer((-1.0) ** np.arange(21), np.r_[0, 0, 0, 4.0, 0, 0, 0, 0, 0, 0])), "speed"),
]


@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_a_hostile_datagram_changes_no_commanded_thrust(plan, predictor, case):
    t_s = FLYING_T_S if case.scenario == "flying" else ANNOUNCED_T_S
    scene = Scene(plan, predictor, t_s)
    try:
        scene.fly_honest(FLYING_T_S - 0.02 if case.scenario == "flying" else -1.0)
        datagram, hostile = case.build(scene)
        (nb_a, cmd_a), (nb_b, cmd_b), refused = scene.step(datagram)
        assert refused == {(case.sender, case.kind): 1}, refused
        assert [(p.vehicle, p.t0_s) for p in nb_a] == [(p.vehicle, p.t0_s) for p in nb_b]
        assert all(np.array_equal(p.states, q.states) for p, q in zip(nb_a, nb_b, strict=True))
        if case.scenario == "flying":
            assert [p.vehicle for p in nb_b] == ["uav1"] and nb_b[0].t0_s == pytest.approx(FLYING_T_S - 0.02)
            assert np.any(cmd_a.f_d_W_n != 0)  # the honest neighbour's downwash is in the command
        else:
            assert nb_a == nb_b == []
        _same(cmd_a, cmd_b)
        if case.matters:
            taken = scene.command([hostile])
            assert taken.thrust_n != cmd_a.thrust_n or not np.array_equal(taken.rate_B_radps, cmd_a.rate_B_radps)
    finally:
        scene.close()


def test_at_least_thirty_hostile_cases_of_every_family():
    kinds = {c.kind for c in CASES}
    assert len(CASES) >= 30
    assert {"unauthenticated", "replay", "session", "version", "shape", "non-finite", "t0", "room", "jump",
            "ready", "speed"} <= kinds


def test_a_plan_at_t0_1e300_does_not_block_the_later_real_plans(plan, predictor):
    scene = Scene(plan, predictor, FLYING_T_S)
    try:
        scene.fly_honest(1.0)
        scene.attacker.sendto(scene.seal(scene.next_plan(t0_s=1e300).encode()), scene.b.address)
        assert _wait(lambda: (scene.b.poll(1.01), scene.b.counters["refused"])[1] == 1)
        for k in range(1, 6):  # the real plans go on being taken
            honest = reference_plan(scene.uav1, 1.0 + 0.02 * k)
            scene._deliver(lambda honest=honest: scene.peer.publish(honest), honest.t0_s + 0.005)
            assert scene.b.latest("uav1").t0_s == honest.t0_s
        assert scene.b.refused == {("uav1", "t0"): 1}
    finally:
        scene.close()


def test_a_grounded_vehicles_plan_is_sent_on_the_floor_not_below_it(plan, predictor):
    """A vehicle spinning up on the ground predicts itself sinking through the floor (the NMPC has no floor), its
    height estimate at rest a little low: sent as it is, its peers would refuse it as outside the room and fly
    without it. The floor holds the vehicle: the nodes below it are sent on it, the rest bit for bit, and the
    sender's own plan is unchanged."""
    scene = Scene(plan, predictor, FLYING_T_S)
    try:
        scene.fly_honest(0.1)
        sinking = reference_plan(scene.uav1, 0.12)
        states = sinking.states.copy()
        states[:, 2] = -0.05 - np.linspace(0.0, 0.6, len(states))  # 0.6 m below the floor at the last node
        states[:, 5] = -0.3
        sinking = SharedPlan("uav1", sinking.t0_s, sinking.dt_s, states)
        scene._deliver(lambda: scene.peer.publish(sinking), 0.125)
        taken = scene.a.latest("uav1")
        assert scene.a.refused == {} and taken.t0_s == sinking.t0_s
        floor_m = plan.room.min_m[2]
        np.testing.assert_array_equal(taken.states[:, 2], np.full(len(states), floor_m))
        np.testing.assert_array_equal(taken.states[:, [0, 1, 3, 4, 5, 6, 7, 8, 9]],
                                      states[:, [0, 1, 3, 4, 5, 6, 7, 8, 9]])
        assert scene.peer.latest("uav1") is sinking  # what the sender's own process holds
        flying = reference_plan(scene.uav1, 0.14)  # above the floor: the same bytes
        scene._deliver(lambda: scene.peer.publish(flying), 0.145)
        np.testing.assert_array_equal(scene.a.latest("uav1").states, flying.states)
    finally:
        scene.close()


def test_a_flood_is_read_a_bounded_number_at_a_time_and_never_raises(plan, predictor):
    from ndp_cli.fly.bus import MAX_DATAGRAMS_PER_POLL

    scene = Scene(plan, predictor, FLYING_T_S)
    try:
        scene.fly_honest(FLYING_T_S - 0.02)
        rng = np.random.default_rng(2)
        for k in range(3 * MAX_DATAGRAMS_PER_POLL):  # as many as the socket's buffer keeps
            scene.attacker.sendto(rng.bytes(int(rng.integers(0, 2000))) if k % 2 else scene.captured[k % 50],
                                  scene.b.address)
        time.sleep(0.05)
        for _ in range(20):
            scene.b.poll(FLYING_T_S)
        assert scene.b.counters["refused"] > 0 and {k for _, k in scene.b.refused} == {"unauthenticated", "replay"}
        (_, cmd_a), (_, cmd_b), _ = scene.step(None)
        _same(cmd_a, cmd_b)

        class Endless:  # a sender faster than the loop: there is always another datagram
            def recv(self, size):
                return b"flood"

        real, scene.b.sock = scene.b.sock, Endless()
        before = scene.b.counters["refused"]
        try:
            assert scene.b.poll(FLYING_T_S) == 0
        finally:
            scene.b.sock = real
        assert scene.b.counters["refused"] - before == MAX_DATAGRAMS_PER_POLL
    finally:
        scene.close()


def test_refusals_are_counted_per_sender_and_check_and_each_kind_is_one_event(plan, predictor):
    scene = Scene(plan, predictor, FLYING_T_S)
    events = []
    try:
        scene.fly_honest(FLYING_T_S - 0.02)
        watch = PeerWatch(scene.b, NAMES, TIMEOUT_S, lambda t, n, e, r: events.append((n, e, r)))
        for _ in range(3):
            scene.attacker.sendto(b"garbage", scene.b.address)
            scene.attacker.sendto(scene.seal(scene.next_plan(t0_s=1e300).encode()), scene.b.address)
        time.sleep(0.05)
        watch.neighbours("uav0", FLYING_T_S)
        stats = watch.stats()["uav0"]
        assert stats["refused"] == {"?": {"unauthenticated": 3}, "uav1": {"t0": 3}} and stats["refused_records"] == 6
        assert [(n, e) for n, e, _ in events] == [("?", "bus_record_refused"), ("uav1", "bus_record_refused")]
        assert events[1][2].startswith("t0: t0 1e+300 s")
    finally:
        scene.close()


# ------------------------------------------------------------------------------------------- Ready and start

def _hostile_ready(**changes) -> Ready:
    fields = {"vehicle": "uav1", "round": 1, "start_wall_s": time.time() + 1.0, "position_W_m": UAV1_START,
              "q_WB": np.array([1.0, 0.0, 0.0, 0.0])}
    fields.update(changes)
    return Ready(**fields)


READY_CASES = [
    ("start 1e6 s ahead", lambda: _hostile_ready(start_wall_s=time.time() + 1e6), "start"),
    ("start 1e6 s past", lambda: _hostile_ready(start_wall_s=time.time() - 1e6), "start"),
    ("start NaN", lambda: _hostile_ready(start_wall_s=float("nan")), "non-finite"),
    ("another round", lambda: _hostile_ready(round=99), "round"),
    ("NaN position", lambda: _hostile_ready(position_W_m=np.array([np.nan, 0.0, 0.0])), "non-finite"),
    ("outside the room", lambda: _hostile_ready(position_W_m=np.array([40.0, 0.0, 0.0])), "room"),
    ("zero attitude", lambda: _hostile_ready(q_WB=np.zeros(4)), "quaternion"),
    ("a vehicle not in the plan", lambda: _hostile_ready(vehicle="uav9"), "sender"),
]


@pytest.mark.parametrize("build,kind", [c[1:] for c in READY_CASES], ids=[c[0] for c in READY_CASES])
def test_a_hostile_ready_never_makes_a_rendezvous(plan, build, kind):
    rx = UdpBus("127.0.0.1:0", [], KEY, RecordChecks.for_flight(plan, ["uav0"], 1))
    peer = UdpBus("127.0.0.1:0", [f"127.0.0.1:{rx.address[1]}"], KEY, RecordChecks.for_flight(plan, ["uav1"], 1))
    try:
        peer.announce(build())
        rv = Rendezvous(rx, "uav0", ["uav1"], 1, timeout_s=0.3)

        class State:
            position_W_m, q_WB, armed = np.array([-0.8, 0.0, 0.0]), np.array([1.0, 0, 0, 0]), False

        with pytest.raises(NdpError, match="no word from uav1 within 0.3 s.*refused: "):
            rv.agree(State())
        assert rx.ready == {} and sum(n for (_, k), n in rx.refused.items() if k == kind) == 1, rx.refused
    finally:
        rx.close()
        peer.close()


def test_a_proposal_that_waited_a_minute_for_the_others_still_counts(plan):
    """A process that announced itself a minute ago proposed a start now past: the latest proposal is the start."""
    rx = UdpBus("127.0.0.1:0", [], KEY, RecordChecks.for_flight(plan, ["uav0"], 1))
    peer = UdpBus("127.0.0.1:0", [f"127.0.0.1:{rx.address[1]}"], KEY, RecordChecks.for_flight(plan, ["uav1"], 1))
    try:
        peer.announce(_hostile_ready(start_wall_s=time.time() - 55.0))

        class State:
            position_W_m, q_WB, armed = np.array([-0.8, 0.0, 0.0]), np.array([1.0, 0, 0, 0]), False

        rv = Rendezvous(rx, "uav0", ["uav1"], 1, lead_s=0.2, timeout_s=2.0)
        t0 = time.time()
        start = rv.agree(State())
        rv.close()
        assert start == pytest.approx(t0 + 0.2, abs=0.1) and rx.refused == {}
    finally:
        rx.close()
        peer.close()


def test_a_start_1e6_s_ahead_arms_nothing(short_plan, monkeypatch):
    """The issue's Ready 10^6 s ahead: the rendezvous fails, and no vehicle is ever armed."""
    import threading

    import ndp_cli.fly.links as links_mod
    from ndp_cli.fly.options import FlyOptions
    from ndp_cli.fly.runner import fly_round
    from ndp_cli.fly.session import sitl_scenario
    from ndp_cli.sim.world import World

    plan = load_plan(short_plan)
    armed = []
    real_arm = links_mod.InProcessLink.arm
    monkeypatch.setattr(links_mod.InProcessLink, "arm", lambda self: (armed.append(self.index), real_arm(self))[1])
    scenario, frames = sitl_scenario(plan, FlyOptions(), 1)
    world = World(scenario, record_truth=False)
    rx = UdpBus("127.0.0.1:0", [], KEY, RecordChecks.for_flight(plan, ["uav0"], 1))
    peer = UdpBus("127.0.0.1:0", [f"127.0.0.1:{rx.address[1]}"], KEY, RecordChecks.for_flight(plan, ["uav1"], 1))
    stop = threading.Event()

    def announce():
        while not stop.is_set():
            peer.announce(_hostile_ready(start_wall_s=time.time() + 1e6))
            stop.wait(0.02)

    thread = threading.Thread(target=announce, daemon=True)
    thread.start()
    try:
        sync = Rendezvous(rx, "uav0", ["uav1"], 1, timeout_s=0.5)
        with pytest.raises(NdpError, match=r"no word from uav1.*refused: uav1: Ready: a start \+1e\+06 s"):
            fly_round(plan, ["uav0"], [links_mod.InProcessLink(world, 0)], links_mod.InProcessDriver(world, frames),
                      [_controller(plan, "uav0")], rx, sync=sync)
        assert armed == [] and not world.commanders[0].armed
    finally:
        stop.set()
        thread.join(1.0)
        rx.close()
        peer.close()


def test_an_agreed_start_too_far_ahead_lands_what_armed(short_plan):
    """Past the rendezvous, a start beyond the window still never leaves a vehicle armed on the ground."""
    import ndp_cli.fly.links as links_mod
    from ndp_cli.fly.bus import LocalBus
    from ndp_cli.fly.options import FlyOptions
    from ndp_cli.fly.runner import FailedRound, fly_round
    from ndp_cli.fly.session import sitl_scenario
    from ndp_cli.sim.world import World

    plan = load_plan(short_plan)
    scenario, frames = sitl_scenario(plan, FlyOptions(), 1)
    world = World(scenario, record_truth=False)

    class Standing:
        position_W_m, q_WB, armed = UAV1_START, np.array([1.0, 0, 0, 0]), False

    class FarSync:  # a start agreed 1e6 s ahead (as a rendezvous without the window would)
        start_wall_s = time.time() + 1e6

        def agree(self, state):
            return self.start_wall_s

        def peer_states(self):
            return {"uav1": Standing()}

    with pytest.raises(FailedRound) as exc:
        fly_round(plan, ["uav0"], [links_mod.InProcessLink(world, 0)], links_mod.InProcessDriver(world, frames),
                  [_controller(plan, "uav0")], LocalBus(), sync=FarSync())
    record = exc.value.record
    assert "ahead (at most 8 s)" in record.error
    assert [e["event"] for e in record.events if e["event"] in ("start_too_far", "disarm_failed")] == ["start_too_far"]
    assert record.still_armed == () and not world.commanders[0].armed


def test_the_agreed_start_is_refused_beyond_the_window_before_arming():
    class Quiet:
        ready: dict = {}
        last_refusal: dict = {}

        def poll(self, now_s=None):
            return 0

        def announce(self, ready):
            pass

    class State:
        position_W_m, q_WB, armed = np.zeros(3), np.array([1.0, 0, 0, 0]), False

    rv = Rendezvous(Quiet(), "uav0", [], 1, lead_s=1e6, timeout_s=0.1)
    with pytest.raises(NdpError, match="the agreed start is 1e\\+06 s ahead .*nothing armed"):
        rv.agree(State())


# ------------------------------------------------------------------------------------------- keys and checks

def test_bus_keys_are_made_and_checked(tmp_path):
    from typer.testing import CliRunner

    from ndp_cli.cli import app

    key = tmp_path / "bus.key"
    r = CliRunner().invoke(app, ["fly", "--new-bus-key", str(key)])
    assert r.exit_code == 0 and len(key.read_bytes()) == bus_auth.NEW_KEY_BYTES and (key.stat().st_mode & 0o077) == 0
    first = key.read_bytes()
    r = CliRunner().invoke(app, ["fly", "--new-bus-key", str(key)])
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert r.exit_code == 2 and len(lines) == 1 and "already exists" in lines[0] and key.read_bytes() == first
    assert bus_auth.read_key(key) == first
    for content, why in ((b"0123456789", "a key of 10 bytes; expected at least 16"),
                         (b"\0" * 32, "not random")):
        bad = tmp_path / "bad.key"
        bad.write_bytes(content)
        with pytest.raises(NdpError, match=f"{bad}: field 'bus_key': .*{why}"):
            bus_auth.read_key(bad)


def test_flying_over_udp_needs_a_key_and_names_that_fit(short_plan, tmp_path):
    from typer.testing import CliRunner

    from ndp_cli.cli import app

    base = ["fly", str(short_plan), "--only", "uav0", "--connect", "udpin:127.0.0.1:39990", "--arm", "--yes",
            "--bus-bind", "127.0.0.1:0", "--bus-peer", "127.0.0.1:39991", "--out", str(tmp_path / "run")]
    r = CliRunner().invoke(app, base)
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert r.exit_code == 2 and len(lines) == 1 and "--new-bus-key FILE" in lines[0] and "field 'bus_key'" in lines[0]
    r = CliRunner().invoke(app, [*base, "--bus-key", str(tmp_path / "missing.key")])
    assert r.exit_code == 2 and "missing.key: field 'bus_key': no such key file" in r.output
    long_names = tmp_path / "long.toml"
    long_names.write_text(SHORT_PLAN.replace('"uav1"', '"a_vehicle_name_of_20b"'))
    key = tmp_path / "bus.key"
    key.write_bytes(KEY)
    r = CliRunner().invoke(app, [*base[:1], str(long_names), *base[2:], "--bus-key", str(key)])
    assert r.exit_code == 2 and "field 'vehicles[1].name': a name of at most 16 bytes" in r.output
    assert not (tmp_path / "run").exists()


def test_the_acceleration_bound_is_the_vehicles_own():
    v = load_vehicle(None)
    # Table I: thrust/weight 4.31, so full thrust and gravity together give (4.31 + 1) g
    assert max_acceleration_mps2(v) == pytest.approx((v.thrust_to_weight + 1.0) * 9.81, rel=1e-3)
    assert max_acceleration_mps2(v) == pytest.approx(52.1, abs=0.1)


def test_a_flight_over_the_bus_under_attack_flies_as_one_without_it(short_plan, tmp_path, monkeypatch):
    """A whole lockstep round with the UDP bus and a hostile sender on it: every command as without the bus."""
    import pandas as pd

    from ndp_cli.fly.options import FlyOptions
    from ndp_cli.fly.session import free_port_base
    from ndp_cli.fly.stage import fly

    key = tmp_path / "bus.key"
    key.write_bytes(KEY)
    bundle = tmp_path / "bundle"
    rng = np.random.default_rng(4)
    sizes = [6, 16, 3]
    write_bundle(bundle, [(rng.normal(0, 0.3, (o, i)), rng.normal(0, 0.05, o))
                          for i, o in zip(sizes[:-1], sizes[1:], strict=True)],
                 {"sizes": sizes, "activation": "relu", "gamma": 0.0,
                  "inputs": [{"name": n} for n in LABEL_FEATURES], "outputs": [{"name": n} for n in LABEL_TARGETS]})
    port = free_port_base(2)
    attacker = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    plan = load_plan(short_plan)
    intruder = reference_plan(_controller(plan, "uav1"), 0.0)

    steps = []

    def attack(t_s: float) -> None:
        if abs(t_s - 3.0) < 0.5:  # mid-flight: a spoofed, an insider's and another version's datagram each step
            steps.append(t_s)
            attacker.sendto(SharedPlan("uav1", t_s, 0.1, intruder.states).encode(), ("127.0.0.1", port))
            sealed = bus_auth.seal(KEY, bus_auth.KIND_PLAN, "uav1", b"intruder", int(t_s * 1e3),
                                   SharedPlan("uav1", t_s, 0.1, intruder.states).encode())
            attacker.sendto(sealed, ("127.0.0.1", port))
            attacker.sendto(_reversion(sealed, 2), ("127.0.0.1", port))

    options = dict(controller="ndp-nmpc", model=bundle)
    try:
        attacked = fly(short_plan, tmp_path / "attacked", FlyOptions(
            **options, bus_bind=f"127.0.0.1:{port}", bus_peers=(f"127.0.0.1:{port + 1}",), bus_key=key),
            on_step=attack)
    finally:
        attacker.close()
    calm = fly(short_plan, tmp_path / "calm", FlyOptions(**options))
    assert attacked.status == calm.status == "complete", attacked.failure
    a = pd.read_parquet(tmp_path / "attacked" / "rounds" / "round_01" / "tracking.parquet")
    c = pd.read_parquet(tmp_path / "calm" / "rounds" / "round_01" / "tracking.parquet")
    for column in ("px_m", "py_m", "pz_m", "fd_x_n", "fd_y_n", "fd_z_n"):  # lockstep: the commands' results
        assert np.array_equal(a[column].to_numpy(), c[column].to_numpy()), column
    assert np.any(a["fd_z_n"] != 0)
    n = len(steps)
    sent = 3 * n
    assert n >= 49 and attacked.manifest["bus"]["refused"] == {"?": {"unauthenticated": n, "version": n},
                                                              "uav1": {"sender": n}}
    assert attacked.manifest["bus"]["authenticated"] == "hmac-sha256"
    assert calm.manifest["bus"] == {"transport": "in-process"}
    summary = json.loads((tmp_path / "attacked" / "summary.json").read_text())
    assert {v: p["refused_records"] for v, p in summary["peer_plans"].items()} == {"uav0": sent, "uav1": sent}
    rm = json.loads((tmp_path / "attacked" / "rounds" / "round_01" / "metrics.json").read_text())
    refusals = [e for e in rm["events"] if e["event"] == "bus_record_refused"]
    assert sorted(e["reason"].split(":")[0] for e in refusals) == ["sender", "unauthenticated", "version"]
