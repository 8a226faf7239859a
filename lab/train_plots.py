"""The figures of a training run, after thesis Figures 5.3 (mass maps), 5.4 (time evolution)
and 5.5 (distribution of failure probabilities). Drawn with matplotlib's Agg backend.

Mass maps use ``space.describe()`` polygons, so every grid is drawn in its own geometry:
squares for the cartesian grids, projected ring sectors for the spherical one, one row per
g3 layer.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from brain.metrics import failure_histogram
from hardware.postures import NAMED_TILTS, NAMED_UP, named_reading


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")  # headless; must precede pyplot
    import matplotlib.pyplot as plt

    return plt


def _moving_mean(v: np.ndarray, w: int) -> np.ndarray:
    if w <= 1 or len(v) < w:
        return v
    c = np.cumsum(np.insert(v, 0, 0.0))
    out = (c[w:] - c[:-w]) / w
    return np.concatenate([np.full(w - 1, np.nan), out])


def plot_mass_maps(path: Path, geometry: dict[str, Any], snapshots: list[dict[str, Any]], space: Any) -> None:
    plt = _plt()
    from matplotlib.collections import PolyCollection

    layers = int(geometry.get("layers", 1))
    cols = max(1, len(snapshots))
    fig, axes = plt.subplots(layers, cols, figsize=(2.6 * cols + 1.0, 2.6 * layers + 0.6), squeeze=False,
                             layout="constrained")
    vmax = max([max(s["mass"]) for s in snapshots] + [1e-9])
    states = geometry["states"]
    sphere = getattr(space, "full_sphere", False)  # L7: the full sphere marks up vectors
    marks = {name: space.project(np.asarray(named_reading(name, 3 if sphere else 2)))
             for name in (NAMED_UP if sphere else NAMED_TILTS)}
    mappable = None
    for c, snap in enumerate(snapshots):
        mass = np.asarray(snap["mass"])
        for layer in range(layers):
            ax = axes[layer][c]
            idx = [s["index"] for s in states if s["layer"] == layer]
            polys = [states[i]["polygon"] for i in idx]
            pc = PolyCollection(polys, array=mass[idx], cmap="inferno", edgecolors="0.5", linewidths=0.5)
            pc.set_clim(0.0, vmax)
            ax.add_collection(pc)
            mappable = pc
            if geometry.get("unreachable"):
                ax.add_collection(PolyCollection([u["polygon"] for u in geometry["unreachable"]],
                                                 facecolors="0.85", edgecolors="0.7", hatch="//", linewidths=0.5))
            ax.add_patch(plt.Circle((0, 0), 1.0, fill=False, color="tab:blue", lw=0.8))
            # A never-visited state has mass only by generalisation; cross it out so the map
            # also shows what was found (section 3.2.4, "found states").
            visits = snap.get("visits")
            if visits is not None:
                for i in idx:
                    if visits[i] == 0:
                        cx, cy = np.mean(np.asarray(states[i]["polygon"]), axis=0)
                        ax.plot(cx, cy, "x", ms=5, color="0.6", mew=0.8)
            for name, (px, py) in marks.items():
                ax.plot(px, py, "o", ms=3, color="tab:cyan")
                ax.annotate(name, (px, py), xytext=(2, 2), textcoords="offset points", fontsize=6, color="tab:cyan")
            ax.set_xlim(-1.05, 1.05)
            ax.set_ylim(-1.05, 1.05)
            ax.set_aspect("equal")
            ax.set_xticks([])
            ax.set_yticks([])
            title = f"iteration {snap['iteration']}"
            if layers > 1:
                title += f", g3 layer {layer + 1}"
            ax.set_title(title, fontsize=8)
    if mappable is not None:
        fig.colorbar(mappable, ax=axes.ravel().tolist(), shrink=0.8, label="mass")
    fig.suptitle(f"mass maps (thesis Figure 5.3), grid {geometry['shape']} ({geometry['kind']}); "
                 "x = never visited", fontsize=9)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_progress(path: Path, rows: list[dict[str, Any]]) -> None:
    plt = _plt()
    it = np.array([r["iteration"] for r in rows])
    vs = np.array([r["visited_states"] for r in rows])
    vsa = np.array([r["visited_sa"] for r in rows])
    n, m = rows[-1]["n_states"], rows[-1]["n_sa"]
    pf = np.array([r["mean_p_fail"] for r in rows])
    rs = np.array([r["reward_s"] or 0.0 for r in rows], dtype=float)
    rsa = np.array([r["reward_sa"] or 0.0 for r in rows], dtype=float)
    w = max(1, len(rows) // 50)
    fig, axes = plt.subplots(3, 1, figsize=(7, 8), sharex=True)
    ax = axes[0]
    ax.plot(it, vs / n, label=f"states (of {n})")
    ax.plot(it, vsa / m, label=f"state-actions (of {m})")
    ax.set_ylabel("visited fraction")
    ax.set_ylim(0, 1.02)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    axes[1].plot(it, pf, color="tab:red")
    axes[1].set_ylabel("mean failure probability")
    axes[1].set_ylim(0, 1.02)
    axes[1].grid(alpha=0.3)
    ax = axes[2]
    ax.plot(it, _moving_mean(rs, w), lw=2.0, label="state reward (KL)")
    ax.plot(it, _moving_mean(rsa, w), lw=0.8, label="state-action reward (KL)")
    ax.set_yscale("symlog", linthresh=1e-3)
    ax.set_ylabel(f"KL reward (mean of {w})")
    ax.set_xlabel("iteration")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.suptitle("time evolution (thesis Figure 5.4)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_p_fail(path: Path, snapshots: list[dict[str, Any]]) -> None:
    plt = _plt()
    cols = max(1, len(snapshots))
    fig, axes = plt.subplots(1, cols, figsize=(2.6 * cols, 2.6), sharey=True, squeeze=False)
    edges = np.linspace(0, 1, 11)
    for c, snap in enumerate(snapshots):
        ax = axes[0][c]
        counts = failure_histogram(np.asarray(snap["p_fail"]))
        ax.bar(edges[:-1], counts, width=0.1, align="edge", color="tab:purple", edgecolor="white")
        ax.set_title(f"iteration {snap['iteration']}", fontsize=8)
        ax.set_xlabel("P(failure)", fontsize=8)
        ax.set_xlim(0, 1)
    axes[0][0].set_ylabel("states")
    fig.suptitle("distribution of failure probabilities (thesis Figure 5.5)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_run(out: Path, geometry: dict[str, Any], rows: list[dict[str, Any]],
             snapshots: list[dict[str, Any]], space: Any) -> list[str]:
    """Write the three figures into ``out``; returns their file names."""
    plot_mass_maps(out / "mass.png", geometry, snapshots, space)
    plot_progress(out / "progress.png", rows)
    plot_p_fail(out / "p_fail.png", snapshots)
    return ["mass.png", "progress.png", "p_fail.png"]
