"""Space-time figure of a run (matplotlib, Agg backend, PNG).

One panel per carriageway: the speed field of ALL vehicles, binned in time and space (mean speed
per cell, km/h), with the trajectories of the equipped vehicles drawn on top. Callers add their
own overlays (messages, predictions) with ``overlay(fig, axes)`` where ``axes`` maps the
carriageway to its Axes, or draw fitted front lines by passing ``front_lines``.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

Overlay = Callable[[Any, dict[int, Any]], None]


def _cols(traj: Any) -> dict[str, np.ndarray]:
    if isinstance(traj, dict):
        return {k: np.asarray(v) for k, v in traj.items()}
    return {name: traj.column(name).to_numpy() for name in traj.column_names}


def speed_field(t_s: np.ndarray, x_m: np.ndarray, v_mps: np.ndarray, t_edges: np.ndarray,
                x_edges: np.ndarray) -> np.ndarray:
    """Mean speed [km/h] per (x, t) cell, NaN where no vehicle was; shape (len(x)-1, len(t)-1)."""
    sums, _, _ = np.histogram2d(x_m, t_s, bins=(x_edges, t_edges), weights=v_mps * 3.6)
    counts, _, _ = np.histogram2d(x_m, t_s, bins=(x_edges, t_edges))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)


def plot_spacetime(traj: Any, path: str | Path, *, length_m: float | None = None, bin_t_s: float = 10.0,
                   bin_x_m: float = 50.0, carriageways: Iterable[int] | None = None, title: str | None = None,
                   front_lines: Iterable[Any] = (), overlay: Overlay | None = None,
                   v_max_kmh: float = 140.0) -> Path:
    """Write the figure to ``path`` and return it. ``traj``: trajectory table or dict of arrays."""
    c = _cols(traj)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    present = sorted(int(x) for x in np.unique(c["carriageway"]))
    cws = present if carriageways is None else list(carriageways)
    if not cws:
        cws = [0]
    t_all = c["t_s"]
    t_lo, t_hi = (float(t_all.min()), float(t_all.max())) if t_all.size else (0.0, 1.0)
    x_hi = float(length_m) if length_m is not None else (float(c["x_m"].max()) if t_all.size else 1.0)
    t_edges = np.arange(t_lo, t_hi + bin_t_s, bin_t_s)
    x_edges = np.arange(0.0, x_hi + bin_x_m, bin_x_m)
    if t_edges.size < 2:
        t_edges = np.array([t_lo, t_lo + bin_t_s])
    fig, axs = plt.subplots(len(cws), 1, figsize=(11, 3.6 * len(cws)), sharex=True, squeeze=False)
    axes: dict[int, Any] = {}
    mesh = None
    lines = list(front_lines)
    for ax, cw in zip(axs[:, 0], cws, strict=True):
        axes[cw] = ax
        m = c["carriageway"] == cw
        field = speed_field(c["t_s"][m], c["x_m"][m], c["v_mps"][m], t_edges, x_edges)
        mesh = ax.pcolormesh(t_edges, x_edges, np.ma.masked_invalid(field), cmap="RdYlGn", vmin=0.0,
                             vmax=v_max_kmh, shading="flat", rasterized=True)
        eq = m & c["equipped"].astype(bool)
        if eq.any():
            vid, t, x = c["vid"][eq], c["t_s"][eq], c["x_m"][eq]
            order = np.lexsort((t, vid))
            vid, t, x = vid[order], t[order], x[order]
            cuts = np.flatnonzero(np.diff(vid)) + 1
            for tt, xx in zip(np.split(t, cuts), np.split(x, cuts), strict=True):
                ax.plot(tt, xx, color="k", lw=0.6, alpha=0.8)
        for line in lines:
            if getattr(line, "carriageway", None) != cw:
                continue
            tt = np.array([line.t_s.min(), line.t_s.max()])
            color = "tab:blue" if line.front.name == "UPSTREAM" else "tab:purple"
            ax.plot(tt, line.x_at(tt), ls="--", lw=1.4, color=color,
                    label=f"{line.front.name.lower()} front {line.c_kmh:+.1f} km/h")
        if any(getattr(ln, "carriageway", None) == cw for ln in lines):
            ax.legend(loc="upper right", fontsize=8)
        direction = "+x" if cw == 0 else "-x"
        ax.set_ylabel(f"x [m]  (carriageway {cw}, drives {direction})")
        ax.set_ylim(0.0, x_hi)
        ax.set_xlim(t_edges[0], t_edges[-1])
    axs[-1, 0].set_xlabel("t [s]")
    if mesh is not None:
        fig.colorbar(mesh, ax=axs[:, 0].tolist(), label="mean speed [km/h]", pad=0.01)
    fig.suptitle(title or "space-time diagram: speed of all vehicles, equipped trajectories in black")
    if overlay is not None:
        overlay(fig, axes)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
