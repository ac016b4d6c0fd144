"""The SITL's telemetry vectors to NED / FRD at once give the frames module's conversions, vector by vector."""

import struct

import numpy as np

from ndp_cli.link.convert import enu_to_ned, flu_to_frd
from ndp_cli.link.endpoint import wire_states


def _exact(values) -> list[bytes]:
    return [struct.pack("<d", v) for v in values]  # -0.0 and NaN's sign bit count


def test_wire_states_match_the_frames_conversions_bit_for_bit():
    rng = np.random.default_rng(2)
    for n in (1, 2, 5):
        arrays = [rng.normal(size=(n, 3)) for _ in range(5)]
        arrays[0][0, 2], arrays[2][0, 1], arrays[4][-1, 2], arrays[1][-1, 0] = -0.0, 0.0, np.nan, -np.inf
        arrays[3][0] = -np.nan
        states = wire_states(*arrays)
        p, v, vb, w, sf = arrays
        for i, st in enumerate(states):
            plain = [enu_to_ned(p[i]), enu_to_ned(v[i]), flu_to_frd(vb[i]), flu_to_frd(w[i]), flu_to_frd(sf[i])]
            fast = [st.position_ned_m, st.velocity_ned_mps, st.velocity_frd_mps, st.omega_frd_radps,
                    st.specific_force_frd_mps2]
            for a, b in zip(fast, plain, strict=True):
                assert isinstance(a, list) and _exact(a) == _exact(b.tolist())
