"""The learned predictor ahead of the reactive baseline in air the project did not write (claims: run in CI).

The chain in three shapes of the SITL's family (``pipelines/air/``), each a short one: a 150 s campaign designed
from the plan, ingest, diagnose, labels beyond the augmented model, γ = 4, one round of NMPC, NMPC-observer,
NDP-NMPC and NDP-NMPC-adaptive, and one of NDP-NMPC fed the SITL's own mean field (the oracle). The network is
learned from the campaign's logs only; the truth is read after the flights, to score. The targets are the full
benchmark's (``benchmarks/air_family.py``): NDP-NMPC's z RMSE at most 1.1 times the oracle's and at most
NMPC-observer's, and NDP-NMPC-adaptive's at most 0.7 times NMPC-observer's.

Each chain runs in a process started in the deterministic mode (``ndp_cli.numerics.pinned_environment``: the
x86-64 baseline kernels, one thread), so its figures are the same on every machine with these library versions.
With each CPU's own kernels they move by as much as the margins: relative_speed's NDP-NMPC was 1.40 cm on an
AVX512 machine and 1.51 cm (1.11x the oracle) on an AVX2 one. Measured in the mode: relative_speed NDP-NMPC 1.47 cm
against the oracle's 1.36 cm (1.08x) and the observer's 4.13 cm, the adaptive controller 1.34 cm (0.32x);
trailing 1.43 cm against 1.61 cm (0.89x) and 4.58 cm, the adaptive controller 1.62 cm (0.35x). In the narrow jet,
the family's hardest air, the paper's inputs are held to the adaptive target alone (NDP-NMPC misses the oracle's
tenth there with the benchmark's 300 s campaigns, see the README): the adaptive controller 2.11 cm against the
observer's 3.93 cm (0.54x; NDP-NMPC 2.21 cm, the oracle 2.31 cm). With the ``wake`` inputs (the neighbour's place
when its wake left it, the speed chosen from the labels) the narrow jet is held to all three: NDP-NMPC 1.25 cm
(0.54x the oracle, 0.32x the observer), the adaptive controller 1.78 cm (0.45x).
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys

import pytest

from ndp_cli import numerics
from ndp_cli.pipeline.demo import PIPELINES

FLOWN = ("nmpc", "nmpc-observer", "ndp-nmpc", "ndp-nmpc-adaptive")


def _pinned_chain(tmp_path, shape: str, inputs: str = "paper") -> dict:
    """The short chain in ``shape``'s air, run in a process started in the deterministic mode; its scores
    (:meth:`ndp_cli.pipeline.air.AirResult.to_dict`)."""
    code = (
        "import json, sys\n"
        "from pathlib import Path\n"
        "from ndp_cli.pipeline.air import AirOptions, lockstep_plan, run_air_chain\n"
        "from ndp_cli.pipeline.demo import PIPELINES\n"
        "out, shape, inputs = Path(sys.argv[1]), sys.argv[2], sys.argv[3]\n"
        "res = run_air_chain(AirOptions(out=out / 'air', scenario=PIPELINES / 'air' / f'{shape}.toml', rounds=1,\n"
        f"    campaign_s=150.0, controllers={FLOWN!r}, inputs=inputs,\n"
        "    plan=lockstep_plan(PIPELINES / 'paper_experiment.toml', out)))\n"
        "(out / 'scores.json').write_text(json.dumps(res.to_dict()))\n"
    )
    env = dict(os.environ) | numerics.pinned_environment() | {numerics.DETERMINISTIC_VARIABLE: "1"}
    done = subprocess.run([sys.executable, "-c", code, str(tmp_path), shape, inputs], env=env, capture_output=True,
                          text=True, timeout=1800)
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads((tmp_path / "scores.json").read_text())


SHAPES = ("trailing", "relative_speed")


@pytest.mark.slow
@pytest.mark.claims
@pytest.mark.parametrize("shape", SHAPES)
def test_ndp_nmpc_within_a_tenth_of_the_oracle_and_ahead_of_the_observer_in_other_air(shape, tmp_path):
    scenario = PIPELINES / "air" / f"{shape}.toml"
    res = _pinned_chain(tmp_path, shape)
    z = res["z_m"]
    assert z["ndp-nmpc"] <= 1.1 * z["oracle"], z
    assert z["ndp-nmpc"] <= z["nmpc-observer"], z
    assert z["ndp-nmpc"] <= 0.25 * z["nmpc"], z  # and the paper's claim holds there too
    assert z["ndp-nmpc-adaptive"] <= 0.7 * z["nmpc-observer"], z
    demo = json.loads((tmp_path / "air" / "chain" / "demo.json").read_text())
    assert demo["air"]["shape"] == shape and demo["air"]["scenario"] == str(scenario)
    fidelity, timing = res["fidelity"], res["timing"]
    assert fidelity["states"] > 100 and 0.7 <= fidelity["peak_ratio"] <= 1.3, fidelity
    assert abs(timing["ndp-nmpc"]["lead_s"]) <= 0.1 and math.isfinite(timing["oracle"]["correlation"])


@pytest.mark.slow
@pytest.mark.claims
def test_ndp_nmpc_adaptive_within_seven_tenths_of_the_observer_in_the_narrow_jet(tmp_path):
    z = _pinned_chain(tmp_path, "narrow_jet")["z_m"]
    assert z["ndp-nmpc-adaptive"] <= 0.7 * z["nmpc-observer"], z
    assert z["ndp-nmpc-adaptive"] <= 0.2 * z["nmpc"], z


@pytest.mark.slow
@pytest.mark.claims
def test_with_the_wake_inputs_ndp_nmpc_meets_every_target_in_the_narrow_jet(tmp_path):
    from ndp_cli.model.bundle import load_bundle

    z = _pinned_chain(tmp_path, "narrow_jet", inputs="wake")["z_m"]
    assert z["ndp-nmpc"] <= 1.1 * z["oracle"], z
    assert z["ndp-nmpc"] <= z["nmpc-observer"], z
    assert z["ndp-nmpc-adaptive"] <= 0.7 * z["nmpc-observer"], z
    bundle = load_bundle(tmp_path / "air" / "chain" / "train" / "gamma_4")
    assert bundle.input_set == "wake" and bundle.meta["input_map"]["how"].startswith("chosen from the labels")
    demo = json.loads((tmp_path / "air" / "chain" / "demo.json").read_text())
    assert demo["train_inputs"] == "wake"
