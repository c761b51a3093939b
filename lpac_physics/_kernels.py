"""Compiled inner loops (Numba). Pure functions on arrays; the typed API lives in the modules that
call them. Every kernel here has a plain NumPy reference in ``tests/`` that it must equal.

Units inside kernels are grid cells: a position p_m in metres is p_m / resolution_m, and cell (i, j)
has its centre at (i + 0.5, j + 0.5).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

# Column moments accumulated per robot, in this order (cell units).
MASS, MASS_X, MASS_Y, COST, AREA, AREA_X, AREA_Y = range(7)
N_MOMENTS = 7


@njit(cache=True, nogil=True)
def column_prefix_sums(values: np.ndarray, prefix: np.ndarray) -> None:
    """prefix[i, j] = sum over rows j' < j of Phi[i, j'] * (1, y, y^2), y = j' + 0.5."""
    width, height = values.shape
    for i in range(width):
        a0 = 0.0
        a1 = 0.0
        a2 = 0.0
        prefix[i, 0, 0] = 0.0
        prefix[i, 0, 1] = 0.0
        prefix[i, 0, 2] = 0.0
        for j in range(height):
            v = values[i, j]
            y = j + 0.5
            a0 += v
            a1 += v * y
            a2 += v * y * y
            prefix[i, j + 1, 0] = a0
            prefix[i, j + 1, 1] = a1
            prefix[i, j + 1, 2] = a2


@njit(cache=True, nogil=True)
def _ndtr(z: float) -> float:
    return 0.5 * math.erfc(-z * 0.7071067811865476)


@njit(cache=True, nogil=True)
def rasterize_gaussians(
    means: np.ndarray,
    sigmas: np.ndarray,
    scales: np.ndarray,
    resolution: float,
    truncation: float,
    out: np.ndarray,
) -> None:
    """out[i, j] += scale_k * P_k(cell) where the cell midpoint is within truncation*sigma_k."""
    width, height = out.shape
    r = resolution
    for k in range(len(sigmas)):
        mx = means[k, 0]
        my = means[k, 1]
        sigma = sigmas[k]
        reach = truncation * sigma
        i0 = max(0, int(math.floor((mx - reach) / r - 0.5)))
        i1 = min(width, int(math.ceil((mx + reach) / r - 0.5)) + 1)
        j0 = max(0, int(math.floor((my - reach) / r - 0.5)))
        j1 = min(height, int(math.ceil((my + reach) / r - 0.5)) + 1)
        if i0 >= i1 or j0 >= j1 or scales[k] == 0.0:
            continue
        ex = np.empty(i1 - i0)
        ey = np.empty(j1 - j0)
        prev = _ndtr((i0 * r - mx) / sigma)
        for i in range(i0, i1):
            cur = _ndtr(((i + 1) * r - mx) / sigma)
            ex[i - i0] = scales[k] * (cur - prev)
            prev = cur
        prev = _ndtr((j0 * r - my) / sigma)
        for j in range(j0, j1):
            cur = _ndtr(((j + 1) * r - my) / sigma)
            ey[j - j0] = cur - prev
            prev = cur
        reach2 = reach * reach
        for i in range(i0, i1):
            dx = (i + 0.5) * r - mx
            dx2 = dx * dx
            for j in range(j0, j1):
                dy = (j + 0.5) * r - my
                if dx2 + dy * dy <= reach2:
                    out[i, j] += ex[i - i0] * ey[j - j0]


@njit(cache=True, nogil=True, inline="always")
def _row_of(y: float, height: int) -> int:
    """First row whose centre j + 0.5 is >= y, clipped to [0, height] (in floats first, so far
    breakpoints and infinities never overflow the integer conversion)."""
    if y <= 0.5:
        return 0
    if y > height - 0.5:
        return height
    return int(math.ceil(y - 0.5))


@njit(cache=True, nogil=True, inline="always")
def _row_after(y: float, height: int) -> int:
    """First row whose centre j + 0.5 is > y, clipped to [0, height]."""
    if y < 0.5:
        return 0
    if y >= height - 0.5:
        return height
    return int(math.floor(y - 0.5)) + 1


@njit(cache=True, nogil=True, inline="always")
def _accumulate(
    out: np.ndarray,
    k: int,
    xc: float,
    px: float,
    py: float,
    col: int,
    j0: int,
    j1: int,
    prefix: np.ndarray,
) -> None:
    m = prefix[col, j1, 0] - prefix[col, j0, 0]
    m1 = prefix[col, j1, 1] - prefix[col, j0, 1]
    m2 = prefix[col, j1, 2] - prefix[col, j0, 2]
    dx = xc - px
    out[k, MASS] += m
    out[k, MASS_X] += xc * m
    out[k, MASS_Y] += m1
    out[k, COST] += dx * dx * m + (m2 - 2.0 * py * m1 + py * py * m)


@njit(cache=True, nogil=True, inline="always")
def _accumulate_masked(
    out: np.ndarray,
    k: int,
    xc: float,
    px: float,
    py: float,
    col: int,
    j0: int,
    j1: int,
    prefix: np.ndarray,
    runs: np.ndarray,
    count: int,
    start: int,
) -> int:
    """Accumulate rows [j0, j1) of column `col` that lie in the sorted runs; returns the index of
    the first run that may still overlap rows >= j1 (runs before it end at or before j0)."""
    q = start
    while q < count and runs[q, 1] <= j0:
        q += 1
    first = q
    while q < count and runs[q, 0] < j1:
        a = max(runs[q, 0], j0)
        b = min(runs[q, 1], j1)
        if b > a:
            _accumulate(out, k, xc, px, py, col, a, b, prefix)
        q += 1
    return first


@njit(cache=True, nogil=True, inline="always")
def _accumulate_area(out: np.ndarray, k: int, xc: float, j0: int, j1: int) -> None:
    n = j1 - j0
    out[k, AREA] += n
    out[k, AREA_X] += xc * n
    out[k, AREA_Y] += 0.5 * n * (j0 + j1)


@njit(cache=True, nogil=True, inline="always")
def _lower_envelope(
    xc: float, xs: np.ndarray, ys: np.ndarray, b: np.ndarray, stack: np.ndarray
) -> int:
    """Nearest-site intervals along the column line x = xc; sites sorted by y (xs, ys).

    The owner of (xc, y) minimises (y - ys_t)^2 + (xc - xs_t)^2, i.e. the line -2 ys_t y + b_t with
    b_t = ys_t^2 + (xc - xs_t)^2. Fills ``stack[:top]`` with the envelope's sites bottom to top
    (and ``b``); returns ``top``. Among equal ys the first in order wins ties.
    """
    n = len(xs)
    for t in range(n):
        d = xc - xs[t]
        b[t] = ys[t] * ys[t] + d * d
    top = 0
    for t in range(n):
        if top > 0 and ys[stack[top - 1]] == ys[t]:
            if b[t] < b[stack[top - 1]]:
                top -= 1
            else:
                continue
        while top >= 2:
            a = stack[top - 2]
            c = stack[top - 1]
            # pop c when line t overtakes a no later than c does (slopes strictly ordered)
            if (b[t] - b[a]) * (ys[c] - ys[a]) <= (b[c] - b[a]) * (ys[t] - ys[a]):
                top -= 1
            else:
                break
        stack[top] = t
        top += 1
    return top


@njit(cache=True, nogil=True, inline="always")
def _breakpoint_row(
    s: int, top: int, stack: np.ndarray, b: np.ndarray, ys: np.ndarray, height: int
) -> int:
    """First row above envelope segment s (its rows are [previous, this))."""
    if s + 1 >= top:
        return height
    t = stack[s]
    u = stack[s + 1]
    return _row_of((b[u] - b[t]) / (2.0 * (ys[u] - ys[t])), height)


# Columns are split into this many chunks summed in a fixed order, so results do not depend on
# the number of threads.
COLUMN_CHUNKS = 8


@njit(cache=True, nogil=True)
def _voronoi_columns(
    col0: int,
    col1: int,
    xs: np.ndarray,
    ys: np.ndarray,
    order: np.ndarray,
    prefix: np.ndarray,
    runs: np.ndarray,
    counts: np.ndarray,
    masked: bool,
    out: np.ndarray,
) -> None:
    n = len(xs)
    height = prefix.shape[1] - 1
    stack = np.empty(n, dtype=np.int64)
    b = np.empty(n, dtype=np.float64)
    for col in range(col0, col1):
        xc = col + 0.5
        top = _lower_envelope(xc, xs, ys, b, stack)
        j0 = 0
        ptr = 0
        count = counts[col] if masked else 0
        for s in range(top):
            j1 = _breakpoint_row(s, top, stack, b, ys, height)
            if j1 > j0:
                t = stack[s]
                k = order[t]
                _accumulate_area(out, k, xc, j0, j1)
                if not masked:
                    _accumulate(out, k, xc, xs[t], ys[t], col, j0, j1, prefix)
                elif count > 0:
                    ptr = _accumulate_masked(
                        out, k, xc, xs[t], ys[t], col, j0, j1, prefix, runs[col], count, ptr
                    )
                j0 = j1


@njit(cache=True, nogil=True, parallel=True)
def voronoi_moments(
    px: np.ndarray,
    py: np.ndarray,
    order: np.ndarray,
    prefix: np.ndarray,
    runs: np.ndarray,
    counts: np.ndarray,
    masked: bool,
    out: np.ndarray,
) -> None:
    """Moments of every robot's discrete Voronoi cell (grid cells owned by their nearest site).

    Column by column, the lower envelope of the sites (``_lower_envelope``) partitions the column
    into owner intervals that share their breakpoints, so every cell is counted exactly once. A
    cell centre on a breakpoint goes to the upper interval. ``order`` sorts the sites by py
    (stable). With ``masked`` the weighted moments count only the cells in
    ``runs[col, :counts[col]]`` (sorted, disjoint [start, end) row runs); the area moments are
    always those of the whole cell. ``out`` (N, N_MOMENTS) is overwritten.
    """
    n = len(px)
    width = prefix.shape[0]
    xs = px[order]
    ys = py[order]
    parts = np.zeros((COLUMN_CHUNKS, n, N_MOMENTS))
    for c in prange(COLUMN_CHUNKS):
        _voronoi_columns(
            c * width // COLUMN_CHUNKS, (c + 1) * width // COLUMN_CHUNKS,
            xs, ys, order, prefix, runs, counts, masked, parts[c],
        )  # fmt: skip
    out[:] = 0.0
    for c in range(COLUMN_CHUNKS):
        out += parts[c]


@njit(cache=True, nogil=True)
def local_voronoi_moments(
    px: np.ndarray,
    py: np.ndarray,
    nbr_ptr: np.ndarray,
    nbr_x: np.ndarray,
    nbr_y: np.ndarray,
    half_window: int,
    prefix: np.ndarray,
    runs: np.ndarray,
    counts: np.ndarray,
    out: np.ndarray,
) -> None:
    """Moments of each robot's own Voronoi cell among itself and its neighbours (CSR lists of
    where it believes each neighbour is: ``nbr_x[e]``, ``nbr_y[e]`` for e in its row),
    clipped to its local window of columns/rows [round(p) - half_window, round(p) + half_window)
    and weighted by the cells in its own runs ``runs[k]`` / ``counts[k]``.

    In column xc the cell of k is the set of y with (y - py_k)^2 + (xc - px_k)^2 <= the same for
    every neighbour j: one linear inequality in y per neighbour. Neighbours at k's own position
    impose nothing (they share the cell). ``out`` (N, N_MOMENTS) is overwritten.
    """
    n = len(px)
    width = prefix.shape[0]
    height = prefix.shape[1] - 1
    out[:] = 0.0
    for k in range(n):
        rx = int(math.floor(px[k] + 0.5))
        ry = int(math.floor(py[k] + 0.5))
        wx0 = max(0, rx - half_window)
        wx1 = min(width, rx + half_window)
        wy0 = max(0, ry - half_window)
        wy1 = min(height, ry + half_window)
        for col in range(wx0, wx1):
            xc = col + 0.5
            lo = -np.inf
            hi = np.inf
            empty = False
            dk = xc - px[k]
            for e in range(nbr_ptr[k], nbr_ptr[k + 1]):
                dj = xc - nbr_x[e]
                dy = nbr_y[e] - py[k]
                rhs = nbr_y[e] * nbr_y[e] - py[k] * py[k] + dj * dj - dk * dk
                if dy > 0.0:
                    hi = min(hi, rhs / (2.0 * dy))
                elif dy < 0.0:
                    lo = max(lo, rhs / (2.0 * dy))
                elif rhs < 0.0:
                    empty = True
                    break
            if empty:
                continue
            j0 = max(wy0, _row_of(lo, height))
            j1 = min(wy1, _row_after(hi, height))  # ties on either side are shared
            if j1 <= j0:
                continue
            _accumulate_area(out, k, xc, j0, j1)
            _accumulate_masked(
                out, k, xc, px[k], py[k], col, j0, j1, prefix, runs[k, col], counts[k, col], 0
            )


@njit(cache=True, nogil=True)
def insert_runs(
    runs: np.ndarray,
    counts: np.ndarray,
    masks: np.ndarray,
    cols: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    added: np.ndarray,
    height: int,
    start: int,
) -> int:
    """Union the row intervals [lo[e], hi[e]) into column cols[e] of mask masks[e], for e >= start,
    clipped to rows [0, height) and columns [0, W) (entries outside are skipped).

    ``runs`` (M, W, R, 2) holds each column's sorted, disjoint, non-touching [start, end) runs and
    ``counts`` (M, W) how many are used. ``added[m]`` grows by the cells newly covered. Returns
    len(cols) when done, or the index of the first entry that needs more than R runs (nothing of
    it applied), so the caller can grow R and resume from there.
    """
    width = runs.shape[1]
    capacity = runs.shape[2]
    for e in range(start, len(cols)):
        c = cols[e]
        a = max(lo[e], 0)
        b = min(hi[e], height)
        if b <= a or c < 0 or c >= width:
            continue
        m = masks[e]
        r = runs[m, c]
        cnt = counts[m, c]
        s = 0
        while s < cnt and r[s, 1] < a:
            s += 1
        t = s
        held = 0
        while t < cnt and r[t, 0] <= b:
            held += r[t, 1] - r[t, 0]
            t += 1
        if t == s:
            if cnt == capacity:
                return e
            for q in range(cnt, s, -1):
                r[q, 0] = r[q - 1, 0]
                r[q, 1] = r[q - 1, 1]
            r[s, 0] = a
            r[s, 1] = b
            counts[m, c] = cnt + 1
            added[m] += b - a
            continue
        new_a = min(a, r[s, 0])
        new_b = max(b, r[t - 1, 1])
        added[m] += (new_b - new_a) - held
        r[s, 0] = new_a
        r[s, 1] = new_b
        gone = t - s - 1
        if gone > 0:
            for q in range(t, cnt):
                r[q - gone, 0] = r[q, 0]
                r[q - gone, 1] = r[q, 1]
            counts[m, c] = cnt - gone
    return len(cols)


@njit(cache=True, nogil=True)
def neighbours_within(px: np.ndarray, py: np.ndarray, radius: float) -> tuple:
    """CSR adjacency (ptr (N+1,), idx) of the undirected graph |p_i - p_j| <= radius, i != j."""
    n = len(px)
    r2 = radius * radius
    deg = np.zeros(n, dtype=np.int64)
    for i in range(n):
        for j in range(i + 1, n):
            dx = px[i] - px[j]
            dy = py[i] - py[j]
            if dx * dx + dy * dy <= r2:
                deg[i] += 1
                deg[j] += 1
    ptr = np.zeros(n + 1, dtype=np.int64)
    for i in range(n):
        ptr[i + 1] = ptr[i] + deg[i]
    idx = np.empty(ptr[n], dtype=np.int64)
    fill = ptr[:-1].copy()
    for i in range(n):
        for j in range(i + 1, n):
            dx = px[i] - px[j]
            dy = py[i] - py[j]
            if dx * dx + dy * dy <= r2:
                idx[fill[i]] = j
                fill[i] += 1
                idx[fill[j]] = i
                fill[j] += 1
    return ptr, idx
