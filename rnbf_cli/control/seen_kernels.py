"""The seen memory's per-frame loops, compiled with numba: a frame's returns and free depths in
one pass over its pixels, the carve in one pass over the voxels under the frustum, the window's
clear columns and its rim.

Compiled because the controller's tick pays a share of every frame (make bench), and written as
array calls a frame is about a hundred of them, each a few microseconds of overhead on data the
render has just pushed out of the caches (docs/decisions.md). Depths and grid coordinates stay
float32, and the homography lookup double precision rounded to the nearest pixel, as OpenCV's
inverse-mapped nearest warp computes it.
"""

from __future__ import annotations

import numpy as np
from numba import njit

UNKNOWN, FREE, OCCUPIED = np.uint8(0), np.uint8(1), np.uint8(2)


@njit(cache=True, nogil=True)
def clean(depth):
    """The frame as float32 metres with 0 where it has no finite reading, and a copy with 1e6
    there instead (no reading is no neighbour, for edges' erosion)."""
    h, w = depth.shape
    d = np.empty((h, w), np.float32)
    far = np.empty((h, w), np.float32)
    for r in range(h):
        for c in range(w):
            v = np.float32(depth[r, c])
            v = v if np.isfinite(v) else np.float32(0.0)
            d[r, c] = v
            far[r, c] = v if v > 0 else np.float32(1e6)
    return d, far


@njit(cache=True, nogil=True, inline="always")
def _edge(d, med, hi, lo, jump, step):
    """seen.edges at one pixel: its depth d, and its 3 x 3 median, maximum and minimum reading."""
    off = np.float32(0.05)
    return abs(d - med) > off + jump * d or (d > 0 and hi - min(lo, d) > off + step * d)


@njit(cache=True, nogil=True)
def edge_mask(depth, med, hi, lo, jump, step):
    """_edge over a frame."""
    h, w = depth.shape
    out = np.empty((h, w), np.bool_)
    for r in range(h):
        for c in range(w):
            out[r, c] = _edge(depth[r, c], med[r, c], hi[r, c], lo[r, c], jump, step)
    return out


@njit(cache=True, nogil=True)
def frame_pixels(depth, med, hi, lo, rays, norm, sigma, R, C, to_cells, origin, off, stride, consts, n, state, limit):
    """Of the pixels with a reading that is not an edge (_edge, on `med`, `hi`, `lo`): each
    one's free depth along the optical axis into `limit` (0 where it shows nothing), and the
    flat voxel index of each picked return (every `stride`-th row and column) that lands in the
    band, above 5 sigma of the floor band and below `top` layers, with whether the voxel was
    free before this frame: the returns in pixel order. A world point p lies in voxel
    floor((p - origin) @ to_cells.T - off); a camera point, camera-to-world R, C, through one
    float32 affine map."""
    jump, step, floor_scale, top, guard, carve_range = consts
    nz = state.shape[0] // (n * n)
    to_grid = np.empty((3, 4), np.float32)
    for r in range(3):
        for c in range(3):
            to_grid[r, c] = to_cells[r, 0] * R[0, c] + to_cells[r, 1] * R[1, c] + to_cells[r, 2] * R[2, c]
        t = (C[0] - origin[0]) * to_cells[r, 0] + (C[1] - origin[1]) * to_cells[r, 1] + (C[2] - origin[2]) * to_cells[r, 2]
        to_grid[r, 3] = t - off[r]
    h, w = depth.shape
    out = np.empty(h * w, np.int64)
    was_free = np.empty(h * w, np.bool_)
    count = 0
    three = np.float32(3.0)
    for r in range(h):
        for c in range(w):
            d = depth[r, c]
            if not (d > 0 and not _edge(d, med[r, c], hi[r, c], lo[r, c], jump, step)):
                limit[r, c] = np.float32(0.0)
                continue
            s = sigma[r, c]
            nr = norm[r, c]
            limit[r, c] = min(d * nr - (guard + three * s), carve_range) / nr
            if stride > 1 and (r % stride != 0 or c % stride != 0):
                continue
            x, y, z = rays[r, c, 0] * d, rays[r, c, 1] * d, rays[r, c, 2] * d
            gk = to_grid[2, 0] * x + to_grid[2, 1] * y + to_grid[2, 2] * z + to_grid[2, 3]
            if not (gk >= s * floor_scale and gk < top):
                continue
            gi = to_grid[0, 0] * x + to_grid[0, 1] * y + to_grid[0, 2] * z + to_grid[0, 3]
            gj = to_grid[1, 0] * x + to_grid[1, 1] * y + to_grid[1, 2] * z + to_grid[1, 3]
            i, j, k = int(np.floor(gi)), int(np.floor(gj)), int(np.floor(gk))
            if i < 0 or i >= n or j < 0 or j >= n:
                continue
            flat = (i * n + j) * nz + min(k, nz - 1)
            out[count] = flat
            was_free[count] = state[flat] == FREE
            count += 1
    return out[:count], was_free[:count]


@njit(cache=True, nogil=True, error_model="numpy")
def carve(state, limit, R, C, K, fan, reach_m, corner, cell, origin, e1, e2, up, heights):
    """Mark FREE each unknown voxel whose centre lies in front of the camera (camera-to-world
    R, C; intrinsics K) at most the free depth (`limit`) of the pixel it projects onto. Only
    the columns under the frustum are read: the box of the unit rays `fan` over the image to
    `reach_m` and of the camera, two columns to spare. A layer's centres lie on a plane, which a
    homography H maps onto the image: layer k's centre at column (i, j) of the box has pixel
    H (j, i, 1), rounded to the nearest as OpenCV's inverse-mapped nearest warp rounds it, and
    depth along the optical axis (i di + j dj) + a, in float32. A voxel already free or
    occupied is left alone: carving only ever turns unknown into free."""
    n, nz = state.shape[0], state.shape[2]
    h, w = limit.shape
    # the box, in columns: the fan's ends from the camera, and the camera
    lo_i = lo_j = hi_i = hi_j = 0.0
    for r in range(fan.shape[0]):
        wx = reach_m * (R[0, 0] * fan[r, 0] + R[0, 1] * fan[r, 1] + R[0, 2] * fan[r, 2])
        wy = reach_m * (R[1, 0] * fan[r, 0] + R[1, 1] * fan[r, 1] + R[1, 2] * fan[r, 2])
        wz = reach_m * (R[2, 0] * fan[r, 0] + R[2, 1] * fan[r, 1] + R[2, 2] * fan[r, 2])
        ci = (wx * e1[0] + wy * e1[1] + wz * e1[2]) / cell
        cj = (wx * e2[0] + wy * e2[1] + wz * e2[2]) / cell
        lo_i, hi_i, lo_j, hi_j = min(lo_i, ci), max(hi_i, ci), min(lo_j, cj), max(hi_j, cj)
    si = ((C[0] - origin[0]) * e1[0] + (C[1] - origin[1]) * e1[1] + (C[2] - origin[2]) * e1[2] - corner[0]) / cell
    sj = ((C[0] - origin[0]) * e2[0] + (C[1] - origin[1]) * e2[1] + (C[2] - origin[2]) * e2[2] - corner[1]) / cell
    i0, i1 = max(int(np.floor(si + lo_i)) - 2, 0), min(int(np.floor(si + hi_i)) + 3, n)
    j0, j1 = max(int(np.floor(sj + lo_j)) - 2, 0), min(int(np.floor(sj + hi_j)) + 3, n)
    if i0 >= i1 or j0 >= j1:
        return
    # camera-frame steps along a layer, and each layer's centre at (i0, j0)
    di, dj, rup, a = np.empty(3), np.empty(3), np.empty(3), np.empty((nz, 3))
    base = np.empty(3)
    for c in range(3):
        base[c] = origin[c] + (corner[0] + (i0 + 0.5) * cell) * e1[c] + (corner[1] + (j0 + 0.5) * cell) * e2[c] - C[c]
    for c in range(3):
        di[c] = cell * (R[0, c] * e1[0] + R[1, c] * e1[1] + R[2, c] * e1[2])
        dj[c] = cell * (R[0, c] * e2[0] + R[1, c] * e2[1] + R[2, c] * e2[2])
        rup[c] = R[0, c] * up[0] + R[1, c] * up[1] + R[2, c] * up[2]
        b = base[0] * R[0, c] + base[1] * R[1, c] + base[2] * R[2, c]
        for k in range(nz):
            a[k, c] = b + heights[k] * rup[c]
    M = np.empty((3, 3))
    fj = np.arange(j1 - j0).astype(np.float32) * np.float32(dj[2])
    cols = np.arange(j1 - j0).astype(np.float64)
    u, v = np.empty(j1 - j0), np.empty(j1 - j0)
    for k in range(nz):
        for r in range(3):  # (j, i, 1) -> (u w, v w, w)
            M[r, 0] = K[r, 0] * dj[0] + K[r, 1] * dj[1] + K[r, 2] * dj[2]
            M[r, 1] = K[r, 0] * di[0] + K[r, 1] * di[1] + K[r, 2] * di[2]
            M[r, 2] = K[r, 0] * a[k, 0] + K[r, 1] * a[k, 1] + K[r, 2] * a[k, 2]
        ak = np.float32(a[k, 2])
        for i in range(i1 - i0):
            fi = np.float32(i) * np.float32(di[2])
            X0, Y0, W0 = M[0, 1] * i + M[0, 2], M[1, 1] * i + M[1, 2], M[2, 1] * i + M[2, 2]
            for j in range(j1 - j0):  # branch-free, so the compiler may vectorise it
                W = W0 + M[2, 0] * cols[j]
                W = 1.0 / W if W != 0 else 0.0
                u[j] = np.rint((X0 + M[0, 0] * cols[j]) * W)
                v[j] = np.rint((Y0 + M[1, 0] * cols[j]) * W)
            row = state[i0 + i, j0:j1, k]
            for j in range(j1 - j0):
                if row[j] != UNKNOWN:
                    continue
                z = (fi + fj[j]) + ak
                if not z > 0 or u[j] < 0 or u[j] >= w or v[j] < 0 or v[j] >= h:
                    continue
                if z <= limit[int(v[j]), int(u[j])]:
                    row[j] = FREE


@njit(cache=True, nogil=True)
def hit(hits, state, flat, was_free, need):
    """Count one frame's returns (flat voxel indices, repeats counted once: every count is read
    before any is written) and set their states: occupied from `need` frames on, else free if
    it was free before the frame, else unknown."""
    now = np.empty(flat.shape[0], np.uint8)
    for c in range(flat.shape[0]):
        now[c] = min(hits[flat[c]], np.uint8(254)) + np.uint8(1)
    for c in range(flat.shape[0]):
        f = flat[c]
        hits[f] = now[c]
        state[f] = OCCUPIED if now[c] >= need else (FREE if was_free[c] else UNKNOWN)


@njit(cache=True, nogil=True)
def close_window(clear):
    """Block the window's border columns (beyond it nothing is known) and return its rim: the
    blocked columns with a clear one among their four neighbours, as (i, j) rows in scan order."""
    ni, nj = clear.shape
    clear[0, :] = 0
    clear[ni - 1, :] = 0
    clear[:, 0] = 0
    clear[:, nj - 1] = 0
    beside = np.zeros((ni, nj), np.bool_)
    count = 0
    for i in range(ni):
        for j in range(nj):
            if clear[i, j]:
                continue
            up, down = i > 0 and clear[i - 1, j], i < ni - 1 and clear[i + 1, j]
            if up or down or (j > 0 and clear[i, j - 1]) or (j < nj - 1 and clear[i, j + 1]):
                beside[i, j] = True
                count += 1
    rim = np.empty((count, 2))
    count = 0
    for i in range(ni):
        for j in range(nj):
            if beside[i, j]:
                rim[count, 0], rim[count, 1] = i, j
                count += 1
    return rim


@njit(cache=True, nogil=True)
def clear_columns(state):
    """seen.SeenSpace.columns_clear on a block of the state (i, j, layer), as uint8 1 or 0: the
    columns free at every layer whose eight neighbours are too (none beyond the block's edge)."""
    ni, nj, nz = state.shape
    free = np.zeros((ni, nj), np.uint8)
    for i in range(ni):
        for j in range(nj):
            f = 1
            for k in range(nz):
                if state[i, j, k] != FREE:
                    f = 0
                    break
            free[i, j] = f
    rows = np.zeros((ni, nj), np.uint8)  # with the neighbours along j
    for i in range(ni):
        for j in range(1, nj - 1):
            rows[i, j] = free[i, j - 1] & free[i, j] & free[i, j + 1]
    out = np.zeros((ni, nj), np.uint8)
    for i in range(1, ni - 1):
        for j in range(nj):
            out[i, j] = rows[i - 1, j] & rows[i, j] & rows[i + 1, j]
    return out
