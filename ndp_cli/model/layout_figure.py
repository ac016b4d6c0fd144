"""A top view of a vehicle's rotor layout (PNG): hubs in ESC index order, spin arrows, body axes."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ndp_cli.artifacts import atomic_path
from ndp_cli.model.allocation import spin_name
from ndp_cli.model.vehicle import Vehicle


def write_layout_figure(vehicle: Vehicle, target: str | Path) -> Path:
    """Write the top view atomically: x (forward) up the page, y (left) to the left, as seen from above."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import FancyArrowPatch

    pos = vehicle.rotor_positions_m
    reach = float(np.max(np.hypot(pos[:, 0], pos[:, 1]))) or 0.1
    radius = 0.35 * reach
    fig, ax = plt.subplots(figsize=(4.2, 4.2))
    for i, (p, s) in enumerate(zip(pos, vehicle.rotor_spin, strict=True)):
        u, w = -p[1], p[0]  # page coordinates: left of the vehicle is left on the page, forward is up
        ax.plot([0, u], [0, w], color="0.5", lw=2, zorder=1)
        colour = "tab:blue" if s > 0 else "tab:orange"
        ax.add_patch(plt.Circle((u, w), radius, fill=False, color=colour, lw=1.5))
        a0, a1 = (np.pi * 0.15, np.pi * 0.85) if s > 0 else (np.pi * 0.85, np.pi * 0.15)  # ccw seen from above
        start = (u + radius * np.cos(a0), w + radius * np.sin(a0))
        end = (u + radius * np.cos(a1), w + radius * np.sin(a1))
        ax.add_patch(FancyArrowPatch(start, end, connectionstyle=f"arc3,rad={0.5 if s > 0 else -0.5}",
                                     arrowstyle="-|>", mutation_scale=12, color=colour))
        ax.text(u, w, f"{i + 1}", ha="center", va="center", fontsize=12, weight="bold")
        ax.text(u, w - 1.25 * radius, spin_name(s), ha="center", va="top", fontsize=8, color=colour)
    ax.annotate("", xy=(0, 0.6 * reach), xytext=(0, 0), arrowprops={"arrowstyle": "->", "color": "k"})
    ax.text(0, 0.65 * reach, "x (front)", ha="center", va="bottom", fontsize=8)
    ax.annotate("", xy=(-0.6 * reach, 0), xytext=(0, 0), arrowprops={"arrowstyle": "->", "color": "k"})
    ax.text(-0.65 * reach, 0, "y", ha="right", va="center", fontsize=8)
    lim = 1.45 * reach
    ax.set_xlim(-lim, lim)
    ax.set_ylim(-lim, lim)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    ax.set_title(f"{vehicle.name}: ESC order, seen from above", fontsize=9)
    target = Path(target)
    with atomic_path(target) as tmp:
        fig.savefig(tmp, dpi=100, format="png")
    plt.close(fig)
    return target
