"""Figures: robots with their enclosing circle or ellipse, the workspace, g(t) and the margins.

Built on ``matplotlib.figure.Figure`` (no pyplot, no GUI backend): safe headless, never shows a
window, and each function returns the figure it made. Lengths in metres, times in seconds.
"""

import numpy as np

__all__ = ["enclosure_outline", "draw_enclosure", "draw_polygons", "draw_discs", "draw_workspace",
           "snapshot_figure", "plan_figure", "group_state_figure", "animation"]


def enclosure_outline(mu, S, rho, abstraction, num=180):
    """Outline (num, 2) of ``{mu + x : x^T Sigma^{-1} x <= rho}`` (or the circle ``sqrt(rho sigma)``)."""
    from .abstraction import as_abstraction

    return as_abstraction(abstraction, 2).outline(mu, S, rho, num)


def draw_enclosure(ax, mu, S, rho, abstraction="covariance", **style):
    xy = enclosure_outline(np.asarray(mu), S, rho, abstraction)
    return ax.plot(xy[:, 0], xy[:, 1], **style)


def draw_polygons(ax, polygons, **style):
    from matplotlib.patches import Polygon

    style = {"facecolor": "0.75", "edgecolor": "0.3", **style}
    for poly in polygons:
        ax.add_patch(Polygon(np.asarray(getattr(poly, "vertices", poly)), closed=True, **style))


def draw_discs(ax, discs, **style):
    from matplotlib.patches import Circle

    style = {"facecolor": "0.75", "edgecolor": "0.3", **style}
    for disc in discs:
        centre, radius = (disc.centre, disc.radius) if hasattr(disc, "centre") else disc
        ax.add_patch(Circle(centre, radius, **style))


def draw_workspace(ax, workspace=None, *, cells=(), obstacles=(), discs=(), reference=None, span=(0.0, 1.0)):
    """Bounds (outline), corridor cells (light), obstacles (grey) and the planned mean path (dotted)."""
    if workspace is not None:
        b = workspace.bounds.vertices
        ax.plot(*np.vstack([b, b[:1]]).T, color="0.3", lw=1.0, label="workspace bounds")
        cells, obstacles, discs = workspace.cells, workspace.polygons, workspace.discs
    for poly in cells:
        p = np.asarray(getattr(poly, "vertices", poly))
        ax.fill(p[:, 0], p[:, 1], facecolor="#eef5ff", edgecolor="#9bb8e0", lw=0.8, zorder=0)
    draw_polygons(ax, obstacles, zorder=1)
    draw_discs(ax, discs, zorder=1)
    if reference is not None:
        path = np.asarray(reference.sample(np.linspace(span[0], span[1], 200)) if hasattr(reference, "sample")
                          else [reference(t) for t in np.linspace(span[0], span[1], 200)])
        ax.plot(path[:, 0], path[:, 1], ":", color="0.4", lw=1, label="planned mean")


def snapshot_figure(result, *, count=8, rhos=None, obstacles=(), discs=(), cells=(), title=None, reference=None,
                    workspace=None, target=None, figsize=(8, 6.5)):
    """Robots at ``count`` evenly spaced control instants (each labelled with its time) with their
    enclosing sets; start and goal marked; stuck robots as red crosses, lost ones in grey.

    Parameters
    ----------
    result : SimulationResult
    rhos : dict of label -> rho, optional
        Enclosing sets to draw around the realised (mu, Sigma); default the run's own rho.
    workspace : Workspace, optional
        Drawn with its bounds, cells and obstacles (else ``obstacles``, ``discs``, ``cells``).
    target : Target, optional
        Its mean is marked as the goal.
    reference : Plan or callable t -> g_d, optional
        Drawn as the dotted path of the planned mean.
    """
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, layout="constrained")
    ax = fig.add_subplot()
    ab = result.abstraction
    rhos = rhos or {f"{result.bound} set (rho = {result.rho:.2f})": result.rho}
    idx = np.unique(np.linspace(0, result.t.size - 1, count).round().astype(int))
    colours = ["tab:red", "tab:blue", "tab:green", "tab:purple"]
    draw_workspace(ax, workspace, cells=cells, obstacles=obstacles, discs=discs, reference=reference,
                   span=(result.t[0], result.t[-1]))
    ids = result.robot_ids
    stuck = result.stuck[ids] if result.stuck.size else np.zeros(ids.size, bool)
    lost = ~result.present[ids]
    shade = np.linspace(0.35, 1.0, idx.size)
    for j, k in enumerate(idx):
        mu, S = ab.unpack(result.g[k])
        pos = result.positions[k]
        ok = ~(stuck | lost)
        ax.scatter(pos[ok, 0], pos[ok, 1], s=9, color=(0, 0, 0, shade[j]), zorder=3, label="robots" if j == 0 else None)
        for c, (label, rho) in enumerate(rhos.items()):
            draw_enclosure(ax, mu, S, rho, ab, color=colours[c % 4], lw=1.1, ls="-" if c == 0 else "--",
                           label=label if j == 0 else None)
        ax.annotate(f"t = {result.t[k]:.2f} s", mu[:2], textcoords="offset points", xytext=(0, 8), fontsize=7,
                    ha="center", color="0.25")
    last = result.positions[-1]
    if stuck.any():
        ax.scatter(last[stuck, 0], last[stuck, 1], marker="x", color="red", s=25, zorder=4, label="stuck robots")
    if lost.any():
        ax.scatter(last[lost, 0], last[lost, 1], marker="o", facecolor="none", edgecolor="0.5", s=25, zorder=4,
                   label="lost robots")
    _start_goal_axes(ax, ab.unpack(result.g[0])[0], target, title)
    return fig


def _start_goal_axes(ax, mu0, target, title):
    """Start and goal marked, equal axes in metres, the legend and the title."""
    ax.plot(*mu0[:2], "s", color="tab:green", ms=7, zorder=5, label="start")
    if target is not None and target.mu is not None:
        ax.plot(*target.mu, "*", color="tab:orange", ms=12, zorder=5, label="goal")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.legend(loc="best", fontsize=8)
    if title:
        ax.set_title(title)


def plan_figure(plan, q0, *, count=8, workspace=None, target=None, title=None, figsize=(8, 6.5)):
    """The planned motion alone (no run): every robot's planned position at ``count`` evenly
    spaced instants (the plan's affine map of the start, exact), the robots' convex hull at each,
    the planned mean's path, start and goal.

    Parameters
    ----------
    plan : Plan
    q0 : (N, 2) array_like
        The start positions the plan moves (the mission's robots).
    workspace : Workspace, optional
    target : Target, optional
        Its mean is marked as the goal.
    """
    from matplotlib.figure import Figure
    from scipy.spatial import ConvexHull

    fig = Figure(figsize=figsize, layout="constrained")
    ax = fig.add_subplot()
    times = np.linspace(0.0, plan.T, count)
    draw_workspace(ax, workspace, reference=plan, span=(0.0, plan.T))
    pos = plan.robot_positions(times, q0)
    shade = np.linspace(0.35, 1.0, count)
    for j, t in enumerate(times):
        p = pos[j]
        ax.scatter(p[:, 0], p[:, 1], s=9, color=(0, 0, 0, shade[j]), zorder=3, label="planned robots" if j == 0 else None)
        if p.shape[0] >= 3:
            hull = p[ConvexHull(p).vertices]
            ax.plot(*np.vstack([hull, hull[:1]]).T, color="tab:red", lw=1.0, label="their convex hull" if j == 0 else None)
        ax.annotate(f"t = {t:.2f} s", p.mean(axis=0), textcoords="offset points", xytext=(0, 8), fontsize=7,
                    ha="center", color="0.25")
    _start_goal_axes(ax, plan.mu[0], target, title or "planned motion (not tracked)")
    return fig


def group_state_figure(result, reference=None, *, separation=None, max_speed=None, figsize=(11, 7)):
    """g(t) against g_d(t), the energy spent, and the margins: containment (relative, on its own
    axis so that a margin sitting on zero is visible), free-space clearance and the closest pair."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, layout="constrained")
    axes = fig.subplots(2, 2)
    ab = result.abstraction
    d, n = ab.dim, ab.size
    names = ab.component_names()
    ax, ax2 = axes[0, 0], axes[0, 1]
    for c in range(d):
        ax.plot(result.t, result.g[:, c], label=names[c])
    for c in range(d, n):
        ax2.plot(result.t, result.g[:, c], label=names[c])
    if reference is not None:
        gd = reference.sample(result.t) if hasattr(reference, "sample") else np.array([reference(t) for t in result.t])
        for c in range(n):
            (ax if c < d else ax2).plot(result.t, gd[:, c], "k:", lw=1)
    ax.set_title("mean [m] (dotted: plan)")
    ax2.set_title("spread [m^2] (dotted: plan)")
    ax.legend(fontsize=8)
    ax2.legend(fontsize=8)
    axes[1, 0].plot(result.t, result.energy, label="energy spent [m^2/s]")
    axes[1, 0].set_title("energy spent, integral sum |u_i|^2 dt [m^2/s]; fastest robot [m/s]")
    if result.speed.size:
        axs = axes[1, 0].twinx()
        axs.plot(result.step_t, result.speed, color="tab:green", lw=0.8, label="fastest robot [m/s]")
        if max_speed is not None:
            axs.axhline(max_speed, color="tab:green", ls="--", lw=0.8, label=f"speed limit {max_speed:g} m/s")
        axs.set_ylabel("speed [m/s]")
        axs.legend(fontsize=7, loc="lower right")
    ax3 = axes[1, 1]
    clearance = result.monitors.get("free space")
    if clearance is not None:
        ax3.plot(result.step_t, clearance, label="worst robot's free-space clearance [m]")
    sep = result.monitors.get("separation")
    if sep is not None:  # the monitor records distance minus the separation (0 without one)
        req = separation or 0.0
        ax3.plot(result.step_t, sep + req, label="closest pair [m]" + (f" (>= {req:g})" if separation else ""))
        if separation:
            ax3.axhline(separation, color="tab:orange", lw=0.8, ls="--")
    ax3.axhline(0, color="k", lw=0.8)
    ax3.set_title("margins (> 0: safe)")
    ax4 = ax3.twinx()
    ax4.plot(result.step_t, result.margin, color="tab:red", lw=1, label=f"containment margin ({result.bound}, right axis)")
    span = max(float(np.abs(result.margin).max()), 1e-12)
    ax4.set_ylim(-1.2 * span, 1.2 * span)
    ax4.set_ylabel("containment margin (relative)")
    lines = ax3.get_legend_handles_labels()
    lines2 = ax4.get_legend_handles_labels()
    ax3.legend(lines[0] + lines2[0], lines[1] + lines2[1], fontsize=7, loc="best")
    for a in axes.ravel():
        a.set_xlabel("t [s]")
    return fig


def animation(result, path, *, frames=40, fps=10, reference=None, workspace=None, dpi=80):
    """Write a GIF of the robots and their enclosing set (Pillow, no ffmpeg). Only the robots, the
    outline and the time are redrawn from frame to frame."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from PIL import Image

    fig = Figure(figsize=(7, 5.5), layout="constrained", dpi=dpi)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    ab = result.abstraction
    draw_workspace(ax, workspace, reference=reference, span=(result.t[0], result.t[-1]))
    allpos = result.positions.reshape(-1, ab.dim)
    pad = 0.1 * np.ptp(allpos, axis=0).max() + 1.0
    ax.set_xlim(allpos[:, 0].min() - pad, allpos[:, 0].max() + pad)
    ax.set_ylim(allpos[:, 1].min() - pad, allpos[:, 1].max() + pad)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    dots = ax.scatter(result.positions[0, :, 0], result.positions[0, :, 1], s=8, color="k", zorder=3, animated=True)
    (outline,) = ax.plot([], [], color="tab:red", lw=1.2, animated=True)
    label = ax.text(0.02, 0.96, "", transform=ax.transAxes, animated=True)
    canvas.draw()
    background = canvas.copy_from_bbox(fig.bbox)
    images = []
    for k in np.unique(np.linspace(0, result.t.size - 1, frames).round().astype(int)):
        canvas.restore_region(background)
        dots.set_offsets(result.positions[k, :, :2])
        mu, S = ab.unpack(result.g[k])
        xy = enclosure_outline(mu, S, result.rho, ab)
        outline.set_data(xy[:, 0], xy[:, 1])
        label.set_text(f"t = {result.t[k]:.2f} s")
        for artist in (dots, outline, label):
            ax.draw_artist(artist)
        canvas.blit(fig.bbox)
        images.append(Image.frombuffer("RGBA", canvas.get_width_height(), bytes(canvas.buffer_rgba())).convert("P"))
    images[0].save(path, format="GIF", save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)
    return path
