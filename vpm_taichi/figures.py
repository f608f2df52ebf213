"""PNG report figures (matplotlib, headless)."""

from __future__ import annotations

from pathlib import Path

import matplotlib
import numpy as np

from .glider import X, Z

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def _save(fig, path: Path) -> Path:
    """Lay out, write (making the folder) and close a figure."""
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


COLORS = {"open loop": "0.45", "LS-TVLQR": "tab:blue", "FD-TVLQR": "tab:red"}


def sweep_figure(sweep, path: Path) -> None:
    """Final cost and position error against the swept initial state (paper Fig. ic-sweep:
    ẋ)."""
    spec = sweep.spec
    fig, (ax_c, ax_e, ax_t) = plt.subplots(3, 1, figsize=(6.5, 8), sharex=True)
    for name, cost in sweep.cost.items():
        ax_c.semilogy(sweep.values, cost, "o-", ms=3, color=COLORS[name], label=name)
        for ax, err, tracking in ((ax_e, sweep.error, False), (ax_t, sweep.tracking, True)):
            ax.plot(sweep.values, 100 * err[name], "o-", ms=3, color=COLORS[name])
            roa = sweep.roa(name, tracking)
            if roa is not None:
                ax.axvspan(*roa, color=COLORS[name], alpha=0.12)
    for ax in (ax_c, ax_e, ax_t):
        ax.axvline(sweep.nominal, color="k", lw=0.5)
    for ax in (ax_e, ax_t):
        ax.axhline(100 * sweep.tolerance, color="k", lw=0.8, ls="--")
    ax_c.set_ylabel("final cost J")
    ax_e.set_ylabel("distance to perch x_d [cm]")
    ax_t.set_ylabel("distance to nominal end [cm]")
    ax_t.set_xlabel(f"initial {spec.symbol} [{spec.unit}]")
    ax_c.legend()
    ax_c.set_title("Initial-condition sweep, closed loop on the VPM")
    _save(fig, path)


CONDITION_COLORS = {
    "undisturbed": "tab:green",
    "uncompensated": "tab:blue",
    "compensated": "tab:red",
    "oracle": "tab:purple",
}


def experiment_figures(results: dict, target, out_dir: Path, stem: str) -> list[Path]:
    """The paper's figures: final error box plot, all trajectories by condition, and the
    sensor interaction times. results: condition → list of FlightLog."""
    paths = []
    conds = [c for c in CONDITION_COLORS if c in results]
    fig, ax = plt.subplots(figsize=(5.5, 4))
    errors = [[100 * f.final_error for f in results[c]] for c in conds]
    ax.boxplot([[e for e in es if np.isfinite(e)] for es in errors], tick_labels=conds)
    ax.set_ylabel("final position error [cm]")
    ax.set_title("Final position error per condition")
    paths.append(_save(fig, out_dir / f"{stem}-final-error.png"))
    fig, ax = plt.subplots(figsize=(7, 3.5))
    for c in conds:
        label = c  # on the first flight drawn (the first may have ended before its first frame)
        for f in results[c]:
            tr = np.asarray(f.truth or f.estimate)
            if tr.ndim != 2 or not len(tr):
                continue
            ax.plot(tr[:, X], tr[:, Z], color=CONDITION_COLORS[c], lw=0.8, label=label)
            label = None
    ax.plot(target[X], target[Z], "k*", ms=10, label="perch")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("z [m]")
    ax.set_aspect("equal")
    ax.legend(fontsize=8)
    ax.set_title("Trajectories of all trials")
    paths.append(_save(fig, out_dir / f"{stem}-trajectories.png"))
    fig, ax = plt.subplots(figsize=(5.5, 3.5))
    for j, c in enumerate(c for c in conds if c != "undisturbed"):
        times = [f.trigger_t for f in results[c] if f.trigger_t is not None]
        ax.plot(times, np.full(len(times), j), "o", color=CONDITION_COLORS[c], label=c)
    ax.set_yticks(range(len([c for c in conds if c != "undisturbed"])))
    ax.set_yticklabels([c for c in conds if c != "undisturbed"])
    ax.set_xlabel("pressure trigger time after launch [s]")
    ax.set_title("Vortex–sensor interaction times")
    paths.append(_save(fig, out_dir / f"{stem}-interaction-times.png"))
    return paths


def theory_figures(report, out_dir: Path, stem: str) -> list[Path]:
    """C_N against s over Wagner's function; |C_L| and phase against k over Theodorsen."""
    w = report.wagner
    fig, ax = plt.subplots(figsize=(6, 3.8))
    ax.plot(w["s"], w["model"], label="VPM (N_b=20, UΔt/c=0.05)")
    ax.plot(w["s_phi"], w["phi"], "k--", label="Wagner φ(s)")
    ax.set_xlabel("s = 2Ut/c")
    ax.set_ylabel("C_N / C_N,steady")
    ax.set_ylim(0.4, 1.05)
    ax.legend()
    ax.set_title("Impulsive start at α = 5°")
    paths = [_save(fig, out_dir / f"{stem}-wagner.png")]
    from . import theory

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(9, 3.6))
    k_ref = np.linspace(0.05, 1.05, 101)
    for motion, style, fn in (
        ("plunge", "tab:blue", theory.plunge_lift),
        ("pitch", "tab:red", theory.pitch_lift),
    ):
        th = report.theodorsen[motion]
        ref = np.array([fn(k) for k in k_ref])
        a1.plot(th["k"], np.abs(th["model"]), "o", color=style, label=f"VPM {motion}")
        a1.plot(k_ref, np.abs(ref), "-", color=style, label=f"Theodorsen {motion}")
        a2.plot(th["k"], np.degrees(np.angle(th["model"])), "o", color=style)
        a2.plot(k_ref, np.degrees(np.angle(ref)), "-", color=style)
    a1.set_xlabel("reduced frequency k")
    a1.set_ylabel("|C_L| per unit amplitude")
    a2.set_xlabel("reduced frequency k")
    a2.set_ylabel("C_L phase [deg]")
    a1.legend(fontsize=7)
    fig.suptitle("Harmonic plunge (per h/b) and pitch about c/4 (per rad)")
    paths.append(_save(fig, out_dir / f"{stem}-theodorsen.png"))
    return paths


def acceleration_error_figure(comparisons, path: Path) -> Path:
    """Histograms of the body-z acceleration errors of both models (paper Fig. zerr)."""
    fig, ax = plt.subplots(figsize=(6, 3.8))
    for name, attr, color in (("VPM", "vpm", "tab:red"), ("flat plate", "flat_plate", "0.4")):
        e = np.concatenate([getattr(c, attr) - c.measured for c in comparisons])
        ax.hist(
            e,
            bins=40,
            alpha=0.55,
            color=color,
            label=f"{name}: mean {e.mean():+.2f}, std {e.std():.2f} m/s²",
        )
    ax.axvline(0, color="k", lw=0.6)
    ax.set_xlabel("predicted − measured body-z acceleration [m/s²]")
    ax.set_ylabel("samples")
    ax.legend(fontsize=8)
    return _save(fig, path)
