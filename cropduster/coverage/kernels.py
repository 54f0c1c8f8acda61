"""The numba-compiled kernels of the coverage (compiled on first call, cached on disk): nearest
generators, weighted centroids, the safe inside test, Lloyd's compiled loop and the distributed
variant's local cell. They call one another, so they share this module (numba's cache checks
each function's own file)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = [
    "brute_nearest",
    "weighted_centroids",
    "surely_inside",
    "lloyd_steps",
    "local_cell",
    "cell_reach",
    "CONVERGED",
    "ITERATIONS_DONE",
    "DOUBT",
]


_BLOCK = 1024  # points per block: their coordinates, best distances and indices fill L1 (32 KiB)


@njit(cache=True, nogil=True)
def brute_nearest(points, generators):  # pragma: no cover (compiled)
    """Nearest generator of each point by every distance (dx*dx + dy*dy, as numpy computes it).
    Generators in index order, a strict < keeps the first of equal distances, as argmin does;
    the inner loop runs over points without a branch, so it vectorises. The points go in blocks
    that stay in L1 over all generators (the same comparisons per point, in the same order)."""
    m, n = points.shape[0], generators.shape[0]
    best = np.zeros(m, dtype=np.intp)
    d2 = np.empty(m)
    px, py, bd = np.empty(_BLOCK), np.empty(_BLOCK), np.empty(_BLOCK)
    bb = np.zeros(_BLOCK, dtype=np.intp)
    for p0 in range(0, m, _BLOCK):
        k = min(_BLOCK, m - p0)
        gx, gy = generators[0, 0], generators[0, 1]
        for q in range(k):
            px[q], py[q] = points[p0 + q, 0], points[p0 + q, 1]
            dx, dy = px[q] - gx, py[q] - gy
            bd[q] = dx * dx + dy * dy
            bb[q] = 0
        for j in range(1, n):
            gx, gy = generators[j, 0], generators[j, 1]
            for q in range(k):
                dx, dy = px[q] - gx, py[q] - gy
                d = dx * dx + dy * dy
                closer = d < bd[q]
                bd[q] = d if closer else bd[q]
                bb[q] = j if closer else bb[q]
        for q in range(k):
            d2[p0 + q], best[p0 + q] = bd[q], bb[q]
    return best, d2


@njit(cache=True, nogil=True)
def weighted_centroids(points, weights, assignment, generators):  # pragma: no cover (compiled)
    """Weighted centroid of each generator's points, and which cells have weight; the sums run
    point by point in order (those np.bincount forms, with the same round-off). Cells without
    weight keep their generator."""
    n = generators.shape[0]
    mass, sx, sy = np.zeros(n), np.zeros(n), np.zeros(n)
    for p in range(points.shape[0]):
        a, w = assignment[p], weights[p]
        mass[a] += w
        sx[a] += w * points[p, 0]
        sy[a] += w * points[p, 1]
    out = generators.copy()
    has = mass > 0
    for i in range(n):
        if has[i]:
            out[i, 0] = sx[i] / mass[i]
            out[i, 1] = sy[i] / mass[i]
    return out, has


@njit(cache=True, nogil=True)
def surely_inside(g, edges, margin):  # pragma: no cover (compiled)
    """Per point: inside the rings by the even-odd rule and farther than `margin` from every
    edge, where a floating-point crossing test cannot err (points it doubts get False)."""
    out = np.zeros(g.shape[0], dtype=np.bool_)
    m2 = margin * margin
    for p in range(g.shape[0]):
        x, y = g[p, 0], g[p, 1]
        inside, clear = False, True
        for e in range(edges.shape[0]):
            x0, y0, x1, y1 = edges[e, 0], edges[e, 1], edges[e, 2], edges[e, 3]
            dx, dy = x1 - x0, y1 - y0
            ll = dx * dx + dy * dy
            t = ((x - x0) * dx + (y - y0) * dy) / ll if ll > 0 else 0.0
            t = min(max(t, 0.0), 1.0)
            ex, ey = x0 + t * dx - x, y0 + t * dy - y
            if ex * ex + ey * ey <= m2:
                clear = False
                break
            if (y0 > y) != (y1 > y) and x < x0 + (y - y0) * dx / dy:
                inside = not inside
        out[p] = clear and inside
    return out


CONVERGED, ITERATIONS_DONE, DOUBT = 0, 1, 2


@njit(cache=True, nogil=True)
def lloyd_steps(
    pts,
    w,
    g,
    best,
    d2,
    edges,
    checked,
    margin,
    limit,  # pragma: no cover
    max_iter,
    energy,
    it,
):
    """Lloyd updates from g (inside; best, d2 its assignment) until converged (step <= limit),
    max_iter updates in all, or a centroid that surely_inside doubts (status DOUBT: `new`
    holds this update's centroids, `has` the cells with weight; nothing of it applied yet)."""
    n = g.shape[0]
    while it < max_iter:
        new, has = weighted_centroids(pts, w, best, g)
        if checked:
            sure = surely_inside(new, edges, margin)
            for i in range(n):
                if has[i] and not sure[i]:
                    return g, best, d2, it, DOUBT, new, has
        step = 0.0
        for i in range(n):
            step = max(step, math.hypot(new[i, 0] - g[i, 0], new[i, 1] - g[i, 1]))
        g = new
        best, d2 = brute_nearest(pts, g)
        it += 1
        energy[it] = np.sum(w * d2)
        if step <= limit:
            return g, best, d2, it, CONVERGED, g, has
    return g, best, d2, it, ITERATIONS_DONE, g, np.zeros(n, dtype=np.bool_)


@njit(cache=True, nogil=True)
def local_cell(i, pts, w, g, radius, hull, exact):  # pragma: no cover (compiled)
    """Drone i's view within `radius`: how many sensors it sees, which points are of its own
    cell (nearest among the drones it sees, ties to the lower index as nearest), the distance
    d_i that the stopping rule R > 2 d_i tests, and its cell's weight and weighted x, y sums
    (point by point in order, as lloyd's centroids).

    rule "paper" (exact=False): d_i = farthest sensor of its cell (as printed; with R below ~3
    sensor spacings a cell can stop early and miss sensors). rule "exact": d_i = farthest point
    of its local continuous cell (bisectors to the drones it knows, cut to the sensors' convex
    hull); then no unknown drone can touch the cell and every sensor of the true cell is within
    R/2 -- the goal equals the centralized one (Cortes et al.'s condition)."""
    m, n = pts.shape[0], g.shape[0]
    gx, gy = g[i, 0], g[i, 1]
    d_g = np.empty(n)
    known = np.empty(n, dtype=np.intp)
    nk = 0
    for j in range(n):
        d_g[j] = math.hypot(g[j, 0] - gx, g[j, 1] - gy)
        if d_g[j] <= radius:  # ascending, contains i
            known[nk] = j
            nk += 1
    px, py = pts[:, 0].copy(), pts[:, 1].copy()
    lo, best = np.full(m, np.inf), np.full(m, -1, dtype=np.intp)
    for q in range(nk):  # nearest known drone of every point: branch-free, so it vectorises
        j = known[q]
        hx, hy = g[j, 0], g[j, 1]
        for p in range(m):
            dx, dy = px[p] - hx, py[p] - hy
            d = dx * dx + dy * dy
            closer = d < lo[p]  # strict: the first (lowest) index keeps a tie
            lo[p] = d if closer else lo[p]
            best[p] = j if closer else best[p]
    mine = np.zeros(m, dtype=np.bool_)
    seen, far = 0, 0.0
    mass, sx, sy = 0.0, 0.0, 0.0
    for p in range(m):
        x, y = px[p], py[p]
        d_s = math.hypot(x - gx, y - gy)
        if d_s > radius:
            continue
        seen += 1
        if best[p] == i:
            mine[p] = True
            far = max(far, d_s)
            mass += w[p]
            sx += w[p] * x
            sy += w[p] * y
    if not exact:
        reach = far if mine.any() else np.inf
    else:
        apart = np.empty(nk, dtype=np.intp)
        na = 0
        for q in range(nk):
            j = known[q]
            if g[j, 0] != gx or g[j, 1] != gy:  # coincident drones share a cell (no bisector)
                apart[na] = j
                na += 1
        others = apart[:na].copy()
        for q in range(1, na):  # stable insertion sort by distance (a handful of drones)
            j, v = others[q], d_g[others[q]]
            r = q - 1
            while r >= 0 and d_g[others[r]] > v:
                others[r + 1] = others[r]
                r -= 1
            others[r + 1] = j
        reach = cell_reach(hull, g, i, others, d_g)
    return seen, mine, reach, mass, sx, sy


@njit(cache=True, nogil=True)
def cell_reach(hull, g, i, others, d_g):  # pragma: no cover (compiled)
    """Farthest point from g_i of the hull cut by the bisectors to `others` (nearest first):
    Sutherland-Hodgman as _clip, compiled. A point closer to g_i than d_ij / 2 is on g_i's side
    of their bisector, so once the cell is that small, that drone and every farther one cut
    nothing and are skipped. (The polygon and its cut share one buffer, `cur` naming the
    polygon: swapping arrays instead took numba four times as long to compile.)"""
    k = hull.shape[0]
    cap = k + others.shape[0] + 2  # each cut adds at most one vertex
    buf = np.empty((2, 2, cap))  # [polygon or cut][x or y][vertex]
    for v in range(k):
        buf[0, 0, v], buf[0, 1, v] = hull[v, 0], hull[v, 1]
    gx, gy = g[i, 0], g[i, 1]
    cur = 0
    reach = 0.0
    for v in range(k):
        reach = max(reach, math.hypot(buf[0, 0, v] - gx, buf[0, 1, v] - gy))
    for q in range(others.shape[0]):
        j = others[q]
        if 2.0 * reach < d_g[j] or k == 0:
            break
        ax, ay = g[j, 0] - gx, g[j, 1] - gy
        b = 0.5 * ((g[j, 0] * g[j, 0] + g[j, 1] * g[j, 1]) - (gx * gx + gy * gy))
        nxt = 1 - cur
        m = 0
        for v in range(k):
            w = v + 1 if v + 1 < k else 0
            pxv, pyv, pxw, pyw = buf[cur, 0, v], buf[cur, 1, v], buf[cur, 0, w], buf[cur, 1, w]
            sp = pxv * ax + pyv * ay - b
            sq = pxw * ax + pyw * ay - b
            if sp <= 0:
                buf[nxt, 0, m], buf[nxt, 1, m] = pxv, pyv
                m += 1
            if (sp < 0 < sq) or (sq < 0 < sp):
                r = sp / (sp - sq)
                buf[nxt, 0, m], buf[nxt, 1, m] = pxv + (pxw - pxv) * r, pyv + (pyw - pyv) * r
                m += 1
        cur, k = nxt, m
        reach = 0.0
        for v in range(k):
            reach = max(reach, math.hypot(buf[cur, 0, v] - gx, buf[cur, 1, v] - gy))
    return reach
