import numpy as np
import pytest

from ndp_cli.fly.bus import LocalBus, SharedPlan, UdpBus
from ndp_cli.fly.predict import DownwashPredictor
from ndp_cli.learn.bundle import write_bundle
from ndp_cli.tables import LABEL_FEATURES, LABEL_TARGETS


def _plan(name, t0, z=1.0, n=21):
    states = np.zeros((n, 10))
    states[:, 0] = np.arange(n) * 0.1  # x moves at 1 m/s
    states[:, 2] = z
    states[:, 3] = 1.0
    states[:, 6] = 1.0
    return SharedPlan(name, t0, 0.1, states)


def test_shared_plan_round_trip_and_interpolation():
    p = _plan("uav1", 2.0)
    q = SharedPlan.decode(p.encode())
    assert q.vehicle == "uav1" and q.t0_s == 2.0 and q.dt_s == 0.1
    np.testing.assert_array_equal(q.states, p.states)
    at = p.at(np.array([1.0, 2.05, 2.55, 99.0]))
    assert at[:, 0] == pytest.approx([0.0, 0.05, 0.55, 2.0])  # held before the first and after the last node
    with pytest.raises(ValueError):
        SharedPlan.decode(b"NDPT" + b"\0" * 10)


def test_local_bus_gives_the_others_latest_plan():
    bus = LocalBus()
    bus.publish(_plan("uav0", 0.0))
    bus.publish(_plan("uav1", 0.0))
    bus.publish(_plan("uav1", 0.5))
    nb = bus.neighbours("uav0")
    assert [p.vehicle for p in nb] == ["uav1"] and nb[0].t0_s == 0.5


def test_udp_bus_carries_plans_between_processes_addresses():
    a = UdpBus("127.0.0.1:0", [])
    b = UdpBus("127.0.0.1:0", [f"127.0.0.1:{a.address[1]}"])
    try:
        b.publish(_plan("uav1", 1.0))
        b.publish(_plan("uav1", 0.5))  # an older plan arriving late does not replace the newer one
        b.sock.sendto(b"garbage", a.address)
        import time

        for _ in range(100):
            a.poll()
            if a.counters["received"] >= 2 and a.counters["malformed"] >= 1:
                break
            time.sleep(0.01)
        nb = a.neighbours("uav0")
        assert [p.vehicle for p in nb] == ["uav1"] and nb[0].t0_s == 1.0
        assert a.counters["malformed"] == 1
    finally:
        a.close()
        b.close()


@pytest.fixture
def constant_bundle(tmp_path):
    """A network whose output is (0, 0, -2) N for every input (zero weights, output bias)."""
    sizes = [6, 4, 3]
    weights = [(np.zeros((4, 6)), np.zeros(4)), (np.zeros((3, 4)), np.array([0.0, 0.0, -2.0]))]
    meta = {"sizes": sizes, "activation": "relu", "gamma": 4.0,
            "inputs": [{"name": n} for n in LABEL_FEATURES], "outputs": [{"name": n} for n in LABEL_TARGETS]}
    return write_bundle(tmp_path / "gamma_4", weights, meta)


def test_prediction_is_gated_by_horizontal_distance(constant_bundle):
    pred = DownwashPredictor(constant_bundle, gating_radius_m=1.0)
    t = 0.1 * np.arange(21)
    own = np.zeros((21, 10))
    own[:, 6] = 1.0
    nb = _plan("uav1", 0.0, z=1.6)
    nb.states[:, 0] = -1.5 + 0.15 * np.arange(21)  # from 1.5 m behind to 1.5 m ahead
    f = pred.sequence(t, own, [nb])
    inside = np.abs(nb.states[:, 0]) <= 1.0
    assert np.all(f[inside, 2] == -2.0) and np.all(f[~inside] == 0.0)
    two = pred.sequence(t, own, [nb, SharedPlan("uav2", 0.0, 0.1, nb.states.copy())])
    np.testing.assert_allclose(two, 2 * f)  # neighbours add up
    wide = DownwashPredictor(constant_bundle, gating_radius_m=2.0).sequence(t, own, [nb])
    assert np.all(wide[:, 2] == -2.0)


def test_predictor_refuses_a_bundle_with_other_features(tmp_path, constant_bundle):
    import json

    meta = json.loads((constant_bundle / "meta.json").read_text())
    meta["inputs"] = [{"name": "x"}] * 6
    (constant_bundle / "meta.json").write_text(json.dumps(meta))
    from ndp_cli.errors import ArtifactError

    with pytest.raises(ArtifactError, match="field 'inputs'"):
        DownwashPredictor(constant_bundle)


def test_fly_refuses_a_bundle_with_a_nan_weight_before_arming(short_plan, tmp_path, constant_bundle, monkeypatch):
    """One NaN weight: a one-line error naming the file, exit 2, before any vehicle is armed; nothing written."""
    from typer.testing import CliRunner

    import ndp_cli.fly.links as links_mod
    from ndp_cli.cli import app

    with np.load(constant_bundle / "model.npz") as npz:
        arrays = {k: npz[k].copy() for k in npz.files}
    arrays["W1"][2, 1] = np.nan
    np.savez(constant_bundle / "model.npz", **arrays)
    armed = []
    real_arm = links_mod.InProcessLink.arm
    monkeypatch.setattr(links_mod.InProcessLink, "arm", lambda self: (armed.append(self.index), real_arm(self))[1])
    r = CliRunner().invoke(app, ["fly", str(short_plan), "--sitl", "--lockstep", "--controller", "ndp-nmpc",
                                 "--model", str(constant_bundle), "--out", str(tmp_path / "new")])
    assert r.exit_code == 2, r.output
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith(f"ERROR: {constant_bundle / 'model.npz'}: field 'W1'")
    assert "non-finite" in lines[0] and armed == [] and not (tmp_path / "new").exists()
