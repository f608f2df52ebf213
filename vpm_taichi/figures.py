"""PNG report figures (matplotlib, headless)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

COLORS = {"open loop": "0.45", "LS-TVLQR": "tab:blue", "FD-TVLQR": "tab:red"}


def sweep_figure(sweep, path: Path) -> None:
    """Final cost and position error against the initial ẋ (paper Fig. ic-sweep)."""
    fig, (ax_c, ax_e, ax_t) = plt.subplots(3, 1, figsize=(6.5, 8), sharex=True)
    for name, cost in sweep.cost.items():
        ax_c.semilogy(sweep.x_dot, cost, "o-", ms=3, color=COLORS[name], label=name)
        for ax, err, tracking in ((ax_e, sweep.error, False), (ax_t, sweep.tracking, True)):
            ax.plot(sweep.x_dot, 100 * err[name], "o-", ms=3, color=COLORS[name])
            roa = sweep.roa(name, tracking)
            if roa is not None:
                ax.axvspan(*roa, color=COLORS[name], alpha=0.12)
    for ax in (ax_c, ax_e, ax_t):
        ax.axvline(sweep.nominal_x_dot, color="k", lw=0.5)
    for ax in (ax_e, ax_t):
        ax.axhline(100 * sweep.tolerance, color="k", lw=0.8, ls="--")
    ax_c.set_ylabel("final cost J")
    ax_e.set_ylabel("distance to perch x_d [cm]")
    ax_t.set_ylabel("distance to nominal end [cm]")
    ax_t.set_xlabel("initial ẋ [m/s]")
    ax_c.legend()
    ax_c.set_title("Initial-condition sweep, closed loop on the VPM")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
