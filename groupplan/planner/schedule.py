"""Which corridor cell each interval uses, and the warm start's path through them.

A mission is split into legs at the waypoints that fix a mean (or a region); each leg runs from
the cell that holds its start to the cell that holds its end, through the chain of cells in
order, and its intervals are shared among those cells in proportion to the path length in each
(at least one interval per cell). Without a corridor every interval uses the bounds.
"""

import numpy as np

from ..errors import InfeasibleProblemError

__all__ = ["schedule", "share", "grid_path", "resample"]


def _holding(cells, point, margin):
    """Indices of the cells that hold ``point`` with ``margin`` to spare."""
    return [i for i, c in enumerate(cells) if c.signed_clearance(point[None])[0] >= margin]


def share(lengths, n):
    """``n`` intervals shared in proportion to ``lengths``, at least one each."""
    lengths = np.maximum(np.asarray(lengths, float), 1e-9)
    ideal = n * lengths / lengths.sum()
    out = np.maximum(1, np.floor(ideal)).astype(int)
    while out.sum() < n:
        out[np.argmax(ideal - out)] += 1
    while out.sum() > n:
        out[np.argmax(np.where(out > 1, out - ideal, -np.inf))] -= 1
    return out


def schedule(workspace, margin, mu0, start_cell, legs, K):
    """Cell of every interval and the warm start's mean at every knot.

    Parameters
    ----------
    workspace : Workspace
    margin : float
        Room a leg's end point needs inside its cell (the robot radius).
    mu0 : (2,) ndarray
    start_cell : int
        The cell that holds the start set.
    legs : list of (knot_from, knot_to, point_to, fits)
        The mission's legs in order, the last ending at knot K at the goal point; ``fits``: the
        cells the formation at the leg's end fits in (None: any cell that holds the point). A
        leg ends in a cell that holds its end point *and* its formation: the first cell along
        the chain that holds the point may be too narrow for the formation there.

    Returns
    -------
    cells : (K,) int ndarray
    mu : (K + 1, 2) ndarray
    """
    cells = workspace.free_cells
    cell_of = np.zeros(K, int)
    mu = np.empty((K + 1, 2))
    mu[0] = mu0
    current, prev = start_cell, np.asarray(mu0, float)
    for a, b, target, fits in legs:
        target = np.asarray(target, float)
        if len(cells) == 1:
            s = (np.arange(a, b + 1) - a)[:, None] / max(b - a, 1)
            mu[a:b + 1] = (1 - s) * prev + s * target
            prev = target
            continue
        holding = _holding(cells, target, margin) or \
            [int(np.argmax([c.signed_clearance(target[None])[0] for c in cells]))]
        if fits:
            holding = [i for i in holding if i in fits] or list(fits)
        end = min(holding, key=lambda i: (abs(i - current), -i))
        step = 1 if end >= current else -1
        chain = list(range(current, end + step, step))
        pts = [prev] + [cells[i].intersection_centroid(cells[j])[0] for i, j in zip(chain[:-1], chain[1:])] + [target]
        pts = np.array(pts, dtype=float)
        if b - a < len(chain):
            raise InfeasibleProblemError(
                f"solver.intervals: the leg from knot {a} to knot {b} passes {len(chain)} corridor cells "
                f"({', '.join(cells[i].name for i in chain)}) in {b - a} intervals; each cell needs at least one: "
                f"use more intervals")
        counts = share(np.linalg.norm(np.diff(pts, axis=0), axis=1), b - a)
        cell_of[a:b] = np.repeat(chain, counts)
        k = a
        for seg, cnt in enumerate(counts):
            s = np.arange(cnt + 1)[:, None] / cnt
            mu[k:k + cnt + 1] = (1 - s) * pts[seg] + s * pts[seg + 1]
            k += cnt
        current, prev = end, target
    return cell_of, mu


def grid_path(workspace, start, goal, clearance, resolution=160):
    """Shortest 8-connected grid path from start to goal through points with at least
    ``clearance`` of free space (Dijkstra); None when there is none. A warm start only."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra

    lo, hi = workspace.bounds.vertices.min(axis=0), workspace.bounds.vertices.max(axis=0)
    step = float(np.max(hi - lo)) / resolution
    nx, ny = int(np.ceil((hi[0] - lo[0]) / step)) + 1, int(np.ceil((hi[1] - lo[1]) / step)) + 1
    X, Y = np.meshgrid(lo[0] + step * np.arange(nx), lo[1] + step * np.arange(ny), indexing="ij")
    pts = np.column_stack([X.ravel(), Y.ravel()])
    free = workspace.clearance(pts, clearance) >= 0
    idx = np.arange(nx * ny).reshape(nx, ny)
    rows, cols, wts = [], [], []
    for dx, dy in ((1, 0), (0, 1), (1, 1), (1, -1)):
        a = idx[max(0, -dx):nx - max(0, dx), max(0, -dy):ny - max(0, dy)].ravel()
        b = idx[max(0, dx):nx - max(0, -dx) or None, max(0, dy):ny - max(0, -dy) or None].ravel()
        ok = free[a] & free[b]
        rows.append(a[ok])
        cols.append(b[ok])
        wts.append(np.full(ok.sum(), step * np.hypot(dx, dy)))
    graph = coo_matrix((np.concatenate(wts), (np.concatenate(rows), np.concatenate(cols))), shape=(nx * ny,) * 2)
    s = int(np.argmin(np.sum((pts - start) ** 2, axis=1) + np.where(free, 0, np.inf)))
    g = int(np.argmin(np.sum((pts - goal) ** 2, axis=1) + np.where(free, 0, np.inf)))
    dist, pred = dijkstra(graph, directed=False, indices=s, return_predecessors=True)
    if not np.isfinite(dist[g]):
        return None
    path = [g]
    while path[-1] != s:
        path.append(pred[path[-1]])
    return np.vstack([start, pts[path[::-1]], goal])


def resample(polyline, count):
    """``count`` points evenly spaced by arc length along a polyline."""
    seg = np.linalg.norm(np.diff(polyline, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    u = np.linspace(0.0, arc[-1], count)
    return np.column_stack([np.interp(u, arc, polyline[:, 0]), np.interp(u, arc, polyline[:, 1])])
