import numpy as np

from ndp_cli.diagnose.data import CONTACT_REASONS, ContactOptions, ground_contact


def _profile(vehicle):
    """Rest on the floor 2 s, climb to 1 m, hover, a fast drop with low thrust at 1 m, land, rest."""
    t = np.arange(0.0, 12.0, 0.01)
    z = np.interp(t, [0, 2, 4, 6, 6.5, 8, 10, 12], [0, 0, 1, 1, 1.0, 1, 0, 0])
    v = np.zeros((len(t), 3))
    v[:, 2] = np.gradient(z, t)
    p = np.zeros((len(t), 3))
    p[:, 2] = z
    thrust = np.full(len(t), vehicle.weight_n)
    thrust[(t < 2) | (t > 10)] = 0.05 * vehicle.weight_n  # idle rotors on the floor
    # in flight at 1 m: thrust at half the weight for 0.1 s, so it accelerates downward at ~g/2
    dip = (t > 6.0) & (t < 6.1)
    thrust[dip] = 0.5 * vehicle.weight_n
    v[dip, 2] = -0.5 * vehicle.gravity_mps2 * (t[dip] - 6.0)
    return t, p, v, thrust


def test_ground_contact_reasons(vehicle):
    t, p, v, thrust = _profile(vehicle)
    reason = ground_contact(t, p, v, thrust, vehicle, ContactOptions(margin_s=0.3))
    names = np.array(("free", *CONTACT_REASONS))[reason]
    assert set(names[t < 1.9]) == {"resting"}
    assert set(names[t > 10.1]) == {"resting"}
    assert set(names[(t > 2.4) & (t < 9.6)]) == {"free"}  # the low-thrust dip in flight stays in
    # take-off from 0 to 0.05 m at 0.5 m/s is 0.1 s of floor contact, then the 0.3 s margin
    lifted = (t > 2.12) & (t < 2.38)
    assert set(names[lifted]) == {"contact_margin"}
    assert np.all(reason[(t > 2.005) & (t < 2.09)] == 1 + CONTACT_REASONS.index("floor_contact"))


def test_ground_contact_without_rotor_speeds_and_disabled(vehicle):
    t, p, v, _ = _profile(vehicle)
    reason = ground_contact(t, p, v, None, vehicle, ContactOptions(margin_s=0.0))
    assert np.all(reason[t < 1.9] > 0) and np.all(reason[(t > 2.2) & (t < 9.8)] == 0)
    assert not ground_contact(t, p, v, None, vehicle, ContactOptions(enabled=False)).any()
