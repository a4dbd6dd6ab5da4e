"""Figures: robots with their enclosing circle or ellipse, the workspace, g(t) and margins.

Built on ``matplotlib.figure.Figure`` (no pyplot, no GUI backend): safe headless, never shows a
window, and each function returns the figure it made.
"""

import numpy as np

__all__ = ["enclosure_outline", "draw_enclosure", "draw_polygons", "draw_discs", "draw_workspace",
           "snapshot_figure", "group_state_figure", "animation"]


def enclosure_outline(mu, S, rho, abstraction, num=180):
    """Outline (num, 2) of ``{mu + x : x^T Sigma^{-1} x <= rho}`` (or the circle ``sqrt(rho sigma)``)."""
    th = np.linspace(0, 2 * np.pi, num)
    circle = np.column_stack([np.cos(th), np.sin(th)])
    if abstraction == "variance":
        return mu + np.sqrt(rho * float(S)) * circle
    L = np.linalg.cholesky(np.asarray(S)[:2, :2])
    return mu[:2] + np.sqrt(rho) * circle @ L.T


def draw_enclosure(ax, mu, S, rho, abstraction, **style):
    xy = enclosure_outline(np.asarray(mu), S, rho, abstraction)
    return ax.plot(xy[:, 0], xy[:, 1], **style)


def draw_polygons(ax, polygons, **style):
    from matplotlib.patches import Polygon

    style = {"facecolor": "0.75", "edgecolor": "0.3", **style}
    for poly in polygons:
        ax.add_patch(Polygon(np.asarray(poly), closed=True, **style))


def draw_discs(ax, discs, **style):
    from matplotlib.patches import Circle

    style = {"facecolor": "0.75", "edgecolor": "0.3", **style}
    for centre, radius in discs:
        ax.add_patch(Circle(centre, radius, **style))


def draw_workspace(ax, cells=(), obstacles=(), discs=(), reference=None, span=(0.0, 1.0)):
    """Corridor cells (light), obstacles (grey) and the reference's mean path (dotted)."""
    for poly in cells:
        p = np.asarray(poly)
        ax.fill(p[:, 0], p[:, 1], facecolor="#eef5ff", edgecolor="#9bb8e0", lw=0.8, zorder=0)
    draw_polygons(ax, obstacles, zorder=1)
    draw_discs(ax, discs, zorder=1)
    if reference is not None:
        path = np.array([reference(t)[:2] for t in np.linspace(span[0], span[1], 200)])
        ax.plot(path[:, 0], path[:, 1], ":", color="0.4", lw=1, label="planned mean")


def snapshot_figure(result, *, count=8, rhos=None, obstacles=(), discs=(), cells=(), title=None,
                    reference=None, figsize=(8, 6.5)):
    """Robots at ``count`` evenly spaced control instants with their enclosing sets.

    Parameters
    ----------
    result : SimulationResult
    rhos : dict of label -> rho, optional
        Enclosing sets to draw around the realised (mu, Sigma); default the run's own rho.
    obstacles : sequence of (k, 2) polygons
    discs : sequence of (centre, radius)
    cells : sequence of (k, 2) polygons
        Free-space cells (corridor), drawn as light outlines.
    reference : callable t -> g_d, optional
        Drawn as the dotted path of the planned mean.
    """
    from matplotlib.figure import Figure

    from .abstraction import unpack

    fig = Figure(figsize=figsize, layout="constrained")
    ax = fig.add_subplot()
    d = result.positions.shape[2]
    rhos = rhos or {f"{result.bound} (rho = {result.rho:.2f})": result.rho}
    idx = np.unique(np.linspace(0, result.t.size - 1, count).round().astype(int))
    colours = ["tab:red", "tab:blue", "tab:green", "tab:purple"]
    draw_workspace(ax, cells, obstacles, discs, reference, (result.t[0], result.t[-1]))
    shade = np.linspace(0.35, 1.0, idx.size)
    for j, k in enumerate(idx):
        mu, S = unpack(result.g[k], d, result.abstraction)
        ax.scatter(result.positions[k, :, 0], result.positions[k, :, 1], s=9, color=(0, 0, 0, shade[j]),
                   zorder=3, label="robots" if j == 0 else None)
        for c, (label, rho) in enumerate(rhos.items()):
            draw_enclosure(ax, mu, S, rho, result.abstraction, color=colours[c % 4], lw=1.1,
                           ls="-" if c == 0 else "--", label=label if j == 0 else None)
    ax.set_aspect("equal")
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    ax.legend(loc="best", fontsize=8)
    if title:
        ax.set_title(title)
    return fig


def group_state_figure(result, reference=None, *, figsize=(10, 6)):
    """g(t) against g_d(t), the energy spent, and the containment margin over time."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, layout="constrained")
    axes = fig.subplots(2, 2)
    d = result.positions.shape[2]
    n = result.g.shape[1]
    names = ["mu_x", "mu_y", "mu_z"][:d] + (["sigma"] if result.abstraction == "variance" else
                                             [f"S{j + 1}{k + 1}" for j in range(d) for k in range(j, d)])
    ax = axes[0, 0]
    for c in range(d):
        ax.plot(result.t, result.g[:, c], label=names[c])
    ax2 = axes[0, 1]
    for c in range(d, n):
        ax2.plot(result.t, result.g[:, c], label=names[c])
    if reference is not None:
        gd = np.array([reference(t) for t in result.t])
        for c in range(n):
            (ax if c < d else ax2).plot(result.t, gd[:, c], "k:", lw=1)
    ax.set_title("mean (dotted: reference)")
    ax2.set_title("spread (dotted: reference)")
    ax.legend(fontsize=8)
    ax2.legend(fontsize=8)
    axes[1, 0].plot(result.t, result.energy)
    axes[1, 0].set_title("energy spent, integral sum |u_i|^2 dt")
    ax3 = axes[1, 1]
    ax3.plot(result.step_t, result.margin, label=f"containment margin ({result.bound}, relative)")
    if result.monitor is not None and np.isfinite(result.monitor).any():
        ax3.plot(result.step_t, result.monitor, label="worst robot's free-space clearance")
    ax3.axhline(0, color="k", lw=0.8)
    ax3.set_title("margins (> 0: safe)")
    ax3.legend(fontsize=8)
    for a in axes.ravel():
        a.set_xlabel("t")
    return fig


def animation(result, path, *, frames=40, fps=10, obstacles=(), discs=(), cells=(), reference=None, dpi=80):
    """Write a GIF of the robots and their enclosing set (matplotlib's Pillow writer: no ffmpeg)."""
    from matplotlib.animation import FuncAnimation, PillowWriter
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from .abstraction import unpack

    fig = Figure(figsize=(7, 5.5), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    d = result.positions.shape[2]
    draw_workspace(ax, cells, obstacles, discs, reference, (result.t[0], result.t[-1]))
    allpos = result.positions.reshape(-1, d)
    pad = 0.1 * np.ptp(allpos, axis=0).max() + 1.0
    ax.set_xlim(allpos[:, 0].min() - pad, allpos[:, 0].max() + pad)
    ax.set_ylim(allpos[:, 1].min() - pad, allpos[:, 1].max() + pad)
    ax.set_aspect("equal")
    dots = ax.scatter(result.positions[0, :, 0], result.positions[0, :, 1], s=8, color="k", zorder=3)
    (outline,) = ax.plot([], [], color="tab:red", lw=1.2)
    title = ax.set_title("")
    idx = np.unique(np.linspace(0, result.t.size - 1, frames).round().astype(int))

    def update(k):
        dots.set_offsets(result.positions[k, :, :2])
        mu, S = unpack(result.g[k], d, result.abstraction)
        xy = enclosure_outline(mu, S, result.rho, result.abstraction)
        outline.set_data(xy[:, 0], xy[:, 1])
        title.set_text(f"t = {result.t[k]:.2f}")
        return dots, outline, title

    anim = FuncAnimation(fig, update, frames=idx, blit=False)
    anim.save(str(path), writer=PillowWriter(fps=fps), dpi=dpi)
    return path
