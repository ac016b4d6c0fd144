"""The demo's campaign with its pilots' references evaluated for the whole flight at once, against step by step.

    .venv/bin/python benchmarks/campaign_reference.py [--pairs 3] [--duration 300]

The campaign (``ndp_cli.campaign.collect.run_campaign``: the demo's cover campaign of the paper plan, seed 1,
lockstep over UDP with the SITL served in this thread) asks each vehicle's flight path for its reference at every
control instant k dt. ``PathReference.at_times`` evaluates all of them in one call before the flight; the
baseline, in the same process and in turn, asks the path instant by instant as before. Figures: medians over the
pairs of the campaign's CPU and wall seconds and of the ratio pair by pair; the logs and truth of both are
asserted equal to the byte every pair.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from ndp_cli.campaign import collect  # noqa: E402
from ndp_cli.campaign.collect import CampaignOptions, run_campaign  # noqa: E402
from ndp_cli.pipeline.demo import PIPELINES  # noqa: E402


class _StepByStep:
    def __init__(self, path):
        self.path = path

    def __call__(self, t_s):
        return collect._reference(self.path, t_s)


def _campaign(folder: Path, duration_s: float, at_once: bool) -> tuple[float, float, bytes]:
    original = collect.PathReference
    collect.PathReference = original if at_once else _StepByStep
    try:
        opts = CampaignOptions(duration_s=duration_s, seed=1, formats=("mcap",), style="cover", vehicles=2,
                               cover_plan=str(PIPELINES / "paper_experiment.toml"))
        cpu0, wall0 = time.process_time(), time.perf_counter()
        result = run_campaign(folder, opts, None)
        cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
    finally:
        collect.PathReference = original
    return cpu, wall, result.logs["mcap"].read_bytes() + result.truth.read_bytes()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=3)
    ap.add_argument("--duration", type=float, default=300.0, help="pattern seconds (the demo's: 300)")
    args = ap.parse_args()
    at_once, by_step, ratios = [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        for pair in range(args.pairs):
            order = (True, False) if pair % 2 == 0 else (False, True)
            runs = {mode: _campaign(Path(tmp) / f"{pair}_{mode}", args.duration, mode) for mode in order}
            if runs[True][2] != runs[False][2]:
                raise SystemExit("the campaigns differ: the references are not the same bits")
            at_once.append(runs[True])
            by_step.append(runs[False])
            ratios.append(runs[True][0] / runs[False][0])
    med = statistics.median
    print(f"the campaign ({args.duration:g} s): {med(r[0] for r in at_once):.1f} CPU s with the references at once "
          f"against {med(r[0] for r in by_step):.1f} s step by step (wall {med(r[1] for r in at_once):.1f} against "
          f"{med(r[1] for r in by_step):.1f} s); ratio {med(ratios):.3f} (min {min(ratios):.3f}, max "
          f"{max(ratios):.3f}, {args.pairs} pairs); the same log and truth bytes every pair")


if __name__ == "__main__":
    main()
