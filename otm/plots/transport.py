"""Renderers for transport results, one per kind of manifold (:data:`RENDERERS`).

Which one draws a manifold is :func:`renderer_for`: its class's entry in
:data:`MANIFOLD_RENDERERS` (nearest in the class MRO, so subclasses inherit it), else
``"generic"``, which only needs ``manifold.embed``.

Every renderer has the signature ``render(manifold, samples, out_dir, title) -> list[Path]``.
``samples`` holds numpy arrays in the manifold's native representation:

* ``source``     (n, *point_shape): draws of P
* ``target``     (n, *point_shape): draws of Q
* ``forward``    (n, *point_shape): T(source), should look like Q
* ``backward``   (n, *point_shape): T^{-1}(target), should look like P
* ``trajectory`` (k, n, *point_shape): points along the geodesics at t = linspace(0, 1, k)

Missing keys are skipped (a figure that needs only missing keys is not written).
Figures are built on :class:`matplotlib.figure.Figure` directly (rendered with Agg by
``savefig``), so no pyplot state, GUI backend or open-figure bookkeeping is involved.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path
from typing import Callable

import numpy as np
import torch
from matplotlib.collections import LineCollection
from matplotlib.colors import LinearSegmentedColormap, Normalize
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from otm.manifolds import SE2, SO3, Circle, Manifold
from otm.manifolds.lookup import for_manifold
from otm.plots.kde import TWO_PI, von_mises_kde

log = logging.getLogger(__name__)

DPI = 150
P_COLOR = "#1f77b4"  # blue: P, t = 0
Q_COLOR = "#d62728"  # red: Q, t = 1
#: colour along the trajectory, blue (t = 0, P) -> purple -> red (t = 1, Q)
T_CMAP = LinearSegmentedColormap.from_list("p_to_q", [P_COLOR, "#7b3fa0", Q_COLOR])
T_NORM = Normalize(0.0, 1.0)

#: caps keeping figures legible and fast for n up to 1e5
MAX_KDE_SAMPLES = 20_000        # per density curve
MAX_TRAJ_KDE_SAMPLES = 3_000    # per time step of a trajectory density
MAX_TRAJ_TIMES = 101            # time steps of a trajectory density
MAX_PATHS = 100                 # individual paths drawn
MAX_ARROWS = 300                # poses drawn per distribution
MAX_SCATTER = 20_000            # trajectory points in a scatter

LABELS = {
    "source": "P (source, given)",
    "target": "Q (target, given)",
    "backward": r"$T^{-1}(Q)$ (learned)",
    "forward": r"$T(P)$ (learned)",
}

Renderer = Callable[[object, dict, Path, str], list[Path]]


# ---- helpers --------------------------------------------------------------------------

def _rng() -> np.random.Generator:
    return np.random.default_rng(0)


def _subsample(n: int, m: int, rng: np.random.Generator) -> np.ndarray:
    """Sorted indices of min(n, m) of n items (all of them when n <= m)."""
    if n <= m:
        return np.arange(n)
    return np.sort(rng.choice(n, size=m, replace=False))


def _title(title: str, what: str) -> str:
    return f"{title}: {what}" if title else what


def _figure(title: str, what: str, figsize: tuple[float, float]) -> Figure:
    fig = Figure(figsize=figsize, layout="constrained")
    fig.suptitle(_title(title, what))
    return fig


def _save(fig: Figure, out_dir: Path, name: str) -> Path:
    path = Path(out_dir) / name
    fig.savefig(path, dpi=DPI)
    fig.clear()
    log.info("wrote %s", path)
    return path


def _traj_subsample(traj, m: int, rng: np.random.Generator, point_shape: tuple[int, ...]):
    """(k, min(n, m), *point_shape) float64 copy of m random paths (no full-size copy)."""
    traj = np.asarray(traj)
    traj = traj.reshape(traj.shape[0], -1, *point_shape)
    return traj[:, _subsample(traj.shape[1], m, rng)].astype(np.float64)


def _times(traj: np.ndarray) -> np.ndarray:
    return np.linspace(0.0, 1.0, traj.shape[0])


def _colored_lines(ax, t: np.ndarray, y: np.ndarray, x: np.ndarray | None = None,
                   lw: float = 0.8, alpha: float = 0.6) -> LineCollection:
    """Paths y[:, j] (against t, or against x[:, j]) as one LineCollection coloured by t."""
    xs = np.broadcast_to(t[:, None], y.shape) if x is None else x
    pts = np.stack([xs, y], axis=-1).transpose(1, 0, 2)          # (paths, k, 2)
    segs = np.concatenate([pts[:, :-1, None], pts[:, 1:, None]], axis=2).reshape(-1, 2, 2)
    tmid = np.broadcast_to(0.5 * (t[:-1] + t[1:]), (pts.shape[0], t.size - 1)).ravel()
    lc = LineCollection(segs, cmap=T_CMAP, norm=T_NORM, linewidths=lw, alpha=alpha)
    lc.set_array(tmid)
    ax.add_collection(lc)
    return lc


def _t_colorbar(fig: Figure, ax, label: str = "t  (0: P, 1: Q)"):
    from matplotlib.cm import ScalarMappable

    sm = ScalarMappable(norm=T_NORM, cmap=T_CMAP)
    return fig.colorbar(sm, ax=ax, label=label)


def _present(samples: dict, *keys: str) -> list[str]:
    return [k for k in keys if samples.get(k) is not None]


# ---- circle (S1, angles) ---------------------------------------------------------------

def finish_circle_density_axes(ax) -> None:
    """Angle ticks on [0, 2pi), density from 0, grid and legend: the circle density panels' frame."""
    _angle_axis(ax.xaxis)
    ax.set_xlim(0.0, TWO_PI)
    ax.set_ylim(bottom=0.0)
    ax.set_ylabel("density (von Mises KDE)")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize="small")


def _angle_axis(axis, label: str = r"$\theta$") -> None:
    ticks = [0.0, 0.5 * math.pi, math.pi, 1.5 * math.pi, TWO_PI]
    names = ["0", r"$\pi/2$", r"$\pi$", r"$3\pi/2$", r"$2\pi$"]
    axis.set_ticks(ticks, names)
    axis.set_label_text(label)


def _unwrap(traj: np.ndarray) -> np.ndarray:
    """Paths theta_0 + cumulative wrapped increments: continuous across 0 / 2pi."""
    d = np.remainder(np.diff(traj, axis=0) + math.pi, TWO_PI) - math.pi
    return np.concatenate([traj[:1], traj[:1] + np.cumsum(d, axis=0)], axis=0)


def _wrapped_polyline(t: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One unwrapped path u(t) drawn mod 2pi: at each crossing of 0 / 2pi the line runs
    to the edge and re-enters at the opposite edge (NaN break, no jump across the plot)."""
    k = np.floor(u / TWO_PI)
    out_x, out_y = [t[0]], [u[0] - TWO_PI * k[0]]
    for j in range(1, t.size):
        if k[j] != k[j - 1]:  # increments are < pi, so at most one boundary per step
            b = TWO_PI * max(k[j - 1], k[j])
            tc = t[j - 1] + (b - u[j - 1]) / (u[j] - u[j - 1]) * (t[j] - t[j - 1])
            up = k[j] > k[j - 1]
            out_x += [tc, np.nan, tc]
            out_y += [TWO_PI if up else 0.0, np.nan, 0.0 if up else TWO_PI]
        out_x.append(t[j])
        out_y.append(u[j] - TWO_PI * k[j])
    return np.asarray(out_x), np.asarray(out_y)


def render_circle(manifold, samples: dict, out_dir: Path, title: str = "") -> list[Path]:
    """``densities.png`` (KDE of P, Q, T(P), T^{-1}(Q)) and ``trajectory.png``."""
    rng = _rng()
    paths: list[Path] = []
    grid = np.linspace(0.0, TWO_PI, 401)

    keys = _present(samples, "source", "target", "backward", "forward")
    if keys:
        fig = _figure(title, "densities on the circle", (7.0, 4.0))
        ax = fig.add_subplot()
        style = {"source": (P_COLOR, "-", 2.0), "target": (Q_COLOR, "-", 2.0),
                 "backward": (P_COLOR, "--", 1.6), "forward": (Q_COLOR, "--", 1.6)}
        for key in keys:
            s = np.asarray(samples[key], dtype=np.float64).ravel()
            s = s[_subsample(s.size, MAX_KDE_SAMPLES, rng)]
            color, ls, lw = style[key]
            ax.plot(grid, von_mises_kde(s, grid), color=color, ls=ls, lw=lw, label=LABELS[key])
        finish_circle_density_axes(ax)
        paths.append(_save(fig, out_dir, "densities.png"))

    traj = samples.get("trajectory")
    if traj is not None:
        traj = _traj_subsample(traj, MAX_TRAJ_KDE_SAMPLES, rng, ())
        t = _times(traj)
        fig = _figure(title, "transport trajectory on the circle", (12.0, 4.4))
        ax_c, ax_h = fig.subplots(1, 2)

        # left: KDE at a few times, coloured by t
        tsel = np.unique(np.linspace(0, t.size - 1, min(t.size, 9)).round().astype(int))
        for j in tsel:
            ax_c.plot(grid, von_mises_kde(traj[j], grid), color=T_CMAP(T_NORM(t[j])),
                      lw=2.0 if j in (0, t.size - 1) else 1.2)
        _angle_axis(ax_c.xaxis)
        ax_c.set_xlim(0.0, TWO_PI)
        ax_c.set_ylim(bottom=0.0)
        ax_c.set_ylabel("density (von Mises KDE)")
        ax_c.set_title(r"density of $\exp_\theta(t\,v)_\# P$ at selected t", fontsize="medium")
        ax_c.grid(alpha=0.3)
        ax_c.legend(handles=[Line2D([], [], color=P_COLOR, lw=2, label="t = 0 (P)"),
                             Line2D([], [], color=Q_COLOR, lw=2, label="t = 1 (Q)")],
                    loc="best", fontsize="small")
        _t_colorbar(fig, ax_c)

        # right: density heat map over (t, theta) with individual paths on top
        tcols = np.unique(np.linspace(0, t.size - 1, min(t.size, MAX_TRAJ_TIMES)).round().astype(int))
        dens = np.stack([von_mises_kde(traj[j], grid) for j in tcols], axis=1)
        mesh = ax_h.pcolormesh(t[tcols], grid, dens, shading="gouraud", cmap="Greys",
                               rasterized=True)
        fig.colorbar(mesh, ax=ax_h, label="density")
        unw = _unwrap(traj[:, _subsample(traj.shape[1], min(MAX_PATHS, 30), rng)])
        ccw = unw[-1] >= unw[0]
        for j in range(unw.shape[1]):
            x, y = _wrapped_polyline(t, unw[:, j])
            ax_h.plot(x, y, lw=0.8, alpha=0.85, color="tab:orange" if ccw[j] else "tab:green")
        _angle_axis(ax_h.yaxis)
        ax_h.set_ylim(0.0, TWO_PI)
        ax_h.set_xlim(0.0, 1.0)
        ax_h.set_xlabel("t  (0: P, 1: Q)")
        ax_h.set_title(r"density over $(t, \theta)$ and sample paths", fontsize="medium")
        n_ccw = int(ccw.sum())
        ax_h.legend(handles=[
            Line2D([], [], color="tab:orange", label=rf"counter-clockwise ($\theta\uparrow$), {n_ccw}"),
            Line2D([], [], color="tab:green", label=rf"clockwise ($\theta\downarrow$), {ccw.size - n_ccw}"),
        ], loc="upper right", fontsize="small", framealpha=0.9)
        paths.append(_save(fig, out_dir, "trajectory.png"))
    return paths


# ---- planar pose (SE2, (x, y, heading)) ------------------------------------------------

def _arrow_length(*arrays: np.ndarray) -> float:
    xy = np.concatenate([a[:, :2] for a in arrays], axis=0)
    ext = float(np.ptp(xy, axis=0).max()) if xy.size else 1.0
    return 0.05 * (ext if ext > 0 else 1.0)


def _quiver(ax, z: np.ndarray, length: float, color, label: str | None = None,
            width: float = 0.004, alpha: float = 0.85):
    return ax.quiver(z[:, 0], z[:, 1], length * np.cos(z[:, 2]), length * np.sin(z[:, 2]),
                     color=color, angles="xy", scale_units="xy", scale=1.0, pivot="mid",
                     width=width, headwidth=4, headlength=4.5, headaxislength=4,
                     alpha=alpha, label=label)


def _plane_limits(ax, xy: np.ndarray, pad: float) -> None:
    """Equal-aspect limits around points xy (n, 2), padded by ``pad`` (arrow length)."""
    lo, hi = xy.min(axis=0) - pad, xy.max(axis=0) + pad
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal", adjustable="box")


def _plane_figsize(xy: np.ndarray, pad: float, ncols: int, extra_w: float = 0.0,
                   panel_w: float = 5.5) -> tuple[float, float]:
    """Figure size whose panels match the equal-aspect data box (plus room for text)."""
    span = np.ptp(xy, axis=0) + 2 * pad
    aspect = float(span[1] / span[0]) if span[0] > 0 else 1.0
    # ~0.6 in of each panel's width go to tick labels; ~1.5 in of height to text
    return panel_w * ncols + extra_w, float(np.clip((panel_w - 0.6) * aspect, 2.5, 9.0)) + 1.5


def _legend_below(ax, handles, ncol: int = 2):
    return ax.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, -0.13),
                     ncol=ncol, fontsize="small", frameon=False)


def _arrow_handle(color, label: str) -> Line2D:
    return Line2D([], [], color=color, marker=r"$\rightarrow$", markersize=13,
                  linestyle="none", label=label)


def render_planar_pose(manifold, samples: dict, out_dir: Path, title: str = "") -> list[Path]:
    """``samples.png`` (P and Q as arrows; learned maps beside) and ``flow.png``."""
    rng = _rng()
    paths: list[Path] = []
    data = {k: np.asarray(v, dtype=np.float64).reshape(-1, 3) for k, v in samples.items()
            if k in LABELS and v is not None}
    if data:
        length = _arrow_length(*data.values())
        panels = [("given", ("source", "target")), ("learned", ("backward", "forward"))]
        panels = [(name, [k for k in keys if k in data]) for name, keys in panels]
        panels = [(name, keys) for name, keys in panels if keys]
        xy = np.concatenate([d[:, :2] for d in data.values()])
        fig = _figure(title, "poses (arrows point along the heading)",
                      _plane_figsize(xy, length, len(panels)))
        axes = np.atleast_1d(fig.subplots(1, len(panels), sharex=True, sharey=True))
        colors = {"source": P_COLOR, "backward": P_COLOR, "target": Q_COLOR, "forward": Q_COLOR}
        _plane_limits(axes[0], xy, length)
        for ax, (name, keys) in zip(axes, panels):
            for key in keys:
                z = data[key][_subsample(len(data[key]), MAX_ARROWS, rng)]
                _quiver(ax, z, length, colors[key])
            _legend_below(ax, [_arrow_handle(colors[k], LABELS[k]) for k in keys])
            ax.set_title(name, fontsize="medium")
            ax.set_xlabel("x")
            ax.set_ylabel("y")
            ax.set_aspect("equal", adjustable="box")
            ax.grid(alpha=0.3)
        paths.append(_save(fig, out_dir, "samples.png"))

    traj = samples.get("trajectory")
    if traj is not None:
        traj = _traj_subsample(traj, MAX_PATHS, rng, (3,))
        t = _times(traj)
        length = _arrow_length(traj[0], traj[-1])
        fig = _figure(title, "optimal flow in the plane",
                      _plane_figsize(traj[..., :2].reshape(-1, 2), length, 1, extra_w=1.3, panel_w=6.5))
        ax = fig.add_subplot()
        _colored_lines(ax, t, traj[..., 1], x=traj[..., 0], lw=0.7, alpha=0.5)
        mids = np.unique(np.searchsorted(t, [0.25, 0.5, 0.75]).clip(1, max(t.size - 2, 1)))
        for j in mids if t.size > 2 else []:
            _quiver(ax, traj[j], 0.7 * length, T_CMAP(T_NORM(t[j])), width=0.003, alpha=0.6)
        _quiver(ax, traj[0], length, P_COLOR)
        _quiver(ax, traj[-1], length, Q_COLOR)
        _legend_below(ax, [_arrow_handle(P_COLOR, "t = 0 (P)"),
                           _arrow_handle(T_CMAP(0.5), "intermediate t"),
                           _arrow_handle(Q_COLOR, "t = 1 (Q)"),
                           Line2D([], [], color=T_CMAP(0.5), lw=1, label="path (x(t), y(t))")],
                      ncol=4)
        ax.set_xlabel("x")
        ax.set_ylabel("y")
        _plane_limits(ax, traj[..., :2].reshape(-1, 2), length)
        ax.grid(alpha=0.3)
        _t_colorbar(fig, ax, label="t  (0: P, 1: Q)")
        paths.append(_save(fig, out_dir, "flow.png"))
    return paths


# ---- rotation (SO3, 3x3 matrices) ------------------------------------------------------

#: component pairs (i, j), (k, l) drawn as R_ij against R_kl; on circles of the form
#: rows of [[cos u, sin u, 0], ...] these move along unit circles
ROTATION_PAIRS: tuple[tuple[tuple[int, int], tuple[int, int]], ...] = (
    ((0, 0), (0, 1)),
    ((1, 0), (1, 1)),
)


def _rlabel(ij: tuple[int, int]) -> str:
    return rf"$R_{{{ij[0] + 1}{ij[1] + 1}}}$"


def render_rotation(manifold, samples: dict, out_dir: Path, title: str = "") -> list[Path]:
    """``components.png`` (pairs of entries of R coloured by t) and ``trajectory.png``
    (four entries of R against t). Entries are labelled 1-based as in the paper."""
    rng = _rng()
    paths: list[Path] = []
    traj = samples.get("trajectory")
    data = {k: np.asarray(v, dtype=np.float64).reshape(-1, 3, 3) for k, v in samples.items()
            if k in LABELS and v is not None}
    if traj is not None:
        k = np.shape(traj)[0]
        traj = _traj_subsample(traj, max(MAX_SCATTER // k, 60), rng, (3, 3))
        t = _times(traj)
        tt = np.broadcast_to(t[:, None], traj.shape[:2]).ravel()
    elif not data:
        return paths

    fig = _figure(title, "rotation-matrix components, P (blue) to Q (red)",
                  (5.0 * len(ROTATION_PAIRS) + 1.0, 5.0))
    axes = np.atleast_1d(fig.subplots(1, len(ROTATION_PAIRS)))
    theta = np.linspace(0.0, TWO_PI, 200)
    for ax, (a, b) in zip(axes, ROTATION_PAIRS):
        ax.plot(np.cos(theta), np.sin(theta), color="0.75", lw=0.8, ls=":", zorder=0)
        handles = []
        if traj is not None:
            ax.scatter(traj[..., a[0], a[1]].ravel(), traj[..., b[0], b[1]].ravel(), c=tt, cmap=T_CMAP, norm=T_NORM, s=3, alpha=0.5, linewidths=0,
                       rasterized=True)
            handles += [Line2D([], [], color=P_COLOR, marker="o", ls="none", label="t = 0 (P)"),
                        Line2D([], [], color=Q_COLOR, marker="o", ls="none", label="t = 1 (Q)")]
        else:
            for key, color in (("source", P_COLOR), ("target", Q_COLOR)):
                if key in data:
                    z = data[key][_subsample(len(data[key]), MAX_SCATTER, rng)]
                    ax.scatter(z[:, a[0], a[1]], z[:, b[0], b[1]], s=3, color=color, alpha=0.5,
                               linewidths=0, rasterized=True)
                    handles.append(Line2D([], [], color=color, marker="o", ls="none",
                                          label=LABELS[key]))
        for key, color, marker in (("forward", "k", "x"), ("backward", "0.35", "+")):
            if key in data:
                z = data[key][_subsample(len(data[key]), 300, rng)]
                ax.scatter(z[:, a[0], a[1]], z[:, b[0], b[1]], s=12, color=color,
                           marker=marker, linewidths=0.6, alpha=0.7)
                handles.append(Line2D([], [], color=color, marker=marker, ls="none",
                                      label=LABELS[key]))
        ax.set_xlabel(_rlabel(a))
        ax.set_ylabel(_rlabel(b))
        ax.set_xlim(-1.12, 1.12)
        ax.set_ylim(-1.12, 1.12)
        ax.set_aspect("equal")
        ax.grid(alpha=0.3)
        _legend_below(ax, handles, ncol=2)
    if traj is not None:
        _t_colorbar(fig, axes.tolist())
    paths.append(_save(fig, out_dir, "components.png"))

    if traj is not None:
        sub = traj[:, _subsample(traj.shape[1], 60, rng)]
        comps = [ij for pair in ROTATION_PAIRS for ij in pair][:4]
        fig = _figure(title, "rotation-matrix components along the trajectory", (10.0, 6.4))
        axes = fig.subplots(2, 2, sharex=True, sharey=True).ravel()
        for ax, ij in zip(axes, comps):
            _colored_lines(ax, t, sub[..., ij[0], ij[1]], lw=0.8, alpha=0.6)
            ax.scatter(np.zeros(sub.shape[1]), sub[0, :, ij[0], ij[1]], s=8, color=P_COLOR,
                       label="t = 0 (P)", zorder=3)
            ax.scatter(np.ones(sub.shape[1]), sub[-1, :, ij[0], ij[1]], s=8, color=Q_COLOR,
                       label="t = 1 (Q)", zorder=3)
            ax.set_ylabel(_rlabel(ij))
            ax.set_xlim(-0.03, 1.03)
            ax.set_ylim(-1.1, 1.1)
            ax.grid(alpha=0.3)
        for ax in axes[2:]:
            ax.set_xlabel("t")
        _t_colorbar(fig, axes.tolist())
        fig.legend(handles=axes[0].get_legend_handles_labels()[0], loc="outside lower center",
                   ncol=2, fontsize="small", frameon=False)
        paths.append(_save(fig, out_dir, "trajectory.png"))
    return paths


# ---- generic (any manifold: its embedding coordinates) ---------------------------------

MAX_GENERIC_COORDS = 4


def _embed(manifold, z: np.ndarray, n_lead: int) -> np.ndarray:
    """manifold.embed of points with n_lead leading batch dims, as (*lead, embed_dim)."""
    z = np.asarray(z)
    lead = z.shape[:n_lead]
    flat = torch.as_tensor(np.ascontiguousarray(z.reshape(-1, *z.shape[n_lead:])))
    with torch.no_grad():
        e = manifold.embed(flat)
    e = e.detach().cpu().numpy() if isinstance(e, torch.Tensor) else np.asarray(e)
    return e.reshape(*lead, -1)


def render_generic(manifold, samples: dict, out_dir: Path, title: str = "") -> list[Path]:
    """``components.png`` (histograms of embedding coordinates) and ``trajectory.png``
    (the first embedding coordinate along a subsample of paths)."""
    rng = _rng()
    paths: list[Path] = []
    keys = _present(samples, "source", "target", "backward", "forward")
    emb = {}
    for key in keys:
        z = np.asarray(samples[key])
        emb[key] = _embed(manifold, z[_subsample(len(z), MAX_KDE_SAMPLES, rng)], 1)
    if emb:
        d = min(MAX_GENERIC_COORDS, min(e.shape[1] for e in emb.values()))
        ncols = min(d, 2)
        nrows = int(math.ceil(d / ncols))
        fig = _figure(title, f"embedding coordinates ({type(manifold).__name__})",
                      (5.0 * ncols + (1.0 if ncols == 1 else 0.0), 3.6 * nrows + 0.4))
        axes = np.atleast_1d(fig.subplots(nrows, ncols, squeeze=False)).ravel()
        style = {"source": dict(color=P_COLOR, histtype="stepfilled", alpha=0.3),
                 "target": dict(color=Q_COLOR, histtype="stepfilled", alpha=0.3),
                 "backward": dict(color=P_COLOR, histtype="step", ls="--", lw=1.6),
                 "forward": dict(color=Q_COLOR, histtype="step", ls="--", lw=1.6)}
        for c in range(d):
            ax = axes[c]
            vals = np.concatenate([e[:, c] for e in emb.values()])
            vals = vals[np.isfinite(vals)]
            lo, hi = (float(vals.min()), float(vals.max())) if vals.size else (0.0, 1.0)
            if hi <= lo:
                lo, hi = lo - 0.5, hi + 0.5
            bins = np.linspace(lo, hi, 41)
            for key, e in emb.items():
                ax.hist(e[:, c], bins=bins, density=True, label=LABELS[key], **style[key])
            ax.set_xlabel(f"embedding coordinate {c + 1}")
            ax.set_ylabel("density")
            ax.grid(alpha=0.3)
        for ax in axes[d:]:
            ax.set_visible(False)
        handles, labels = axes[0].get_legend_handles_labels()
        fig.legend(handles, labels, loc="outside lower center", ncol=2 * ncols,
                   fontsize="small", frameon=False)
        paths.append(_save(fig, out_dir, "components.png"))

    traj = samples.get("trajectory")
    if traj is not None:
        traj = np.asarray(traj)
        t = _times(traj)
        sub = traj[:, _subsample(traj.shape[1], MAX_PATHS, rng)]      # native dtype for embed
        e0 = _embed(manifold, sub, 2)[..., 0]                      # (k, paths)
        fig = _figure(title, "first embedding coordinate along the trajectory", (7.0, 4.4))
        ax = fig.add_subplot()
        _colored_lines(ax, t, e0, lw=0.9, alpha=0.6)
        ax.scatter(np.zeros(e0.shape[1]), e0[0], s=10, color=P_COLOR, label="t = 0 (P)", zorder=3)
        ax.scatter(np.ones(e0.shape[1]), e0[-1], s=10, color=Q_COLOR, label="t = 1 (Q)", zorder=3)
        ax.set_xlim(-0.03, 1.03)
        ax.autoscale(axis="y")
        ax.set_xlabel("t")
        ax.set_ylabel("embedding coordinate 1")
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize="small")
        _t_colorbar(fig, ax)
        paths.append(_save(fig, out_dir, "trajectory.png"))
    return paths


#: renderer name -> function; register new kinds here
RENDERERS: dict[str, Renderer] = {
    "circle": render_circle,
    "planar_pose": render_planar_pose,
    "rotation": render_rotation,
    "generic": render_generic,
}

#: manifold class -> renderer name in :data:`RENDERERS`; a class with no entry (in its
#: MRO) is drawn by ``"generic"``
MANIFOLD_RENDERERS: dict[type[Manifold], str] = {
    Circle: "circle",
    SE2: "planar_pose",
    SO3: "rotation",
}


def renderer_for(manifold) -> Renderer:
    """The renderer of the manifold's class (nearest entry in its MRO), else ``"generic"``."""
    kind = for_manifold(MANIFOLD_RENDERERS, manifold)
    if kind is not None and kind not in RENDERERS:
        log.info("no renderer %r for %r, using 'generic'", kind, manifold)
    return RENDERERS.get(kind, RENDERERS["generic"])
