"""What the camera has seen of the robot's height band: a voxel memory, fed by the same depth
frames and poses as the map, that a barrier can trust where a learned field extrapolates.

A forward camera never sees the floor under and just ahead of the robot, and a map trained
with the floor masked out has nothing there but the network's guess. The memory keeps, for
every voxel of the band from just above the floor to `band_top`:
- free: its centre projects onto a pixel whose ray passes it (up to a guard before the
  return, and at most CARVE_RANGE_M from the camera): every voxel in view is tested, as a
  projective TSDF integrates, however sparse the rays are at range;
- occupied: returns of HITS_TO_OCCUPY frames landed in it above the floor band (sticky: nothing
  clears it); with fewer, a voxel earlier frames showed free stays free, any other is unknown
  until a later ray passes through it;
- unknown: neither.
A column of the plane is clear when every voxel of it and of its eight neighbours is free.
`distance(xi)` is the exact distance from a planar point to the nearest square of a column that
is not clear (the window's border counts as one: beyond it nothing is known). So
distance(xi) >= r means the disc of radius r holds only clear columns: nothing seen there, and
nothing unseen, at any height of the band.
Bounded: a square of the plane around the first frame, `half_size_m` each way; beyond it, all
is unknown.
"""

from __future__ import annotations

import math

import numpy as np

from rnbf_cli.control import seen_kernels as kernels
from rnbf_cli.control.plane import PlanarFrame
from rnbf_cli.control.seen_kernels import FREE, OCCUPIED, UNKNOWN

CELL_M = 0.04  # a column's side: a column beside a surface's is blocked too (columns_clear), so the memory keeps 4-8 cm off it
CARVE_RANGE_M = 4.0  # free space is carved this far along a ray at most (a robot at 1 m/s needs 4 s of it)
GUARD_M = 0.03  # free space stops this far before a return, besides 3 sigma of the noise at its depth
EDGE_JUMP = 0.05  # a flying pixel lies this far from its neighbours' median, per metre of depth (and 5 cm)
STEP_JUMP = 0.6  # a pixel at a depth step sees its 3 x 3 neighbourhood span this much of its depth (and 5 cm)
RAYS_PER_FRAME = 10_000  # pixels a frame is read at, unless a stride is given (a 128 x 80 camera: all)
HITS_TO_OCCUPY = 2  # frames that must put a return in a voxel: a noise tail lands once, a surface every frame
WINDOW_M = 6.0  # the square around the camera whose distances the controller reads (3 m either way: 3 s at 1 m/s)
_SQUARE = np.ones((3, 3), np.uint8)  # a pixel's 3 x 3 neighbourhood, for OpenCV's filters


class SeenSpace:
    def __init__(
        self,
        frame: PlanarFrame,
        height: float,
        cell: float = CELL_M,
        layer: float = 0.1,
        floor_band: float = 0.06,
        half_size_m: float = 16.0,
        stride: int | None = None,
        noise=None,
    ):
        self.frame, self.cell, self.height, self.floor_band = frame, cell, height, floor_band
        self.nz = max(1, int(math.ceil((height - floor_band) / layer)))
        self.layer = (height - floor_band) / self.nz  # the band ends at the robot's top: above it nothing matters
        self.n = int(math.ceil(2 * half_size_m / cell))
        self.half = half_size_m
        self.stride, self.noise = stride, noise
        self.corner = None  # planar coordinates of the grid's lower corner, set by the first frame
        self.heights = floor_band + (np.arange(self.nz) + 0.5) * self.layer  # each layer's centre above the floor
        self._to_cells = np.stack([frame.e1 / cell, frame.e2 / cell, frame.up / self.layer])  # world offset -> grid
        self._off = None  # the grid's lower corner, in cells and layers above the floor band: _place
        # the kernels' float32 constants: edges' jumps; 5 sigma of the floor band (with a return per
        # pixel, a 3 sigma tail of the floor would be dozens of voxels a frame) and the band's top,
        # in layers; free space's guard and reach
        top = (height + cell - floor_band) / self.layer  # a cell over the band's top
        consts = (EDGE_JUMP, STEP_JUMP, 5.0 / self.layer, top, GUARD_M, CARVE_RANGE_M)
        self._consts = tuple(np.float32(c) for c in consts)
        # written through now (np.full, not the lazily mapped np.zeros): a frame then never waits
        # on the kernel to map the pages its rays first reach, hundreds of them a frame at the start
        self.state = np.full((self.n, self.n, self.nz), UNKNOWN, np.uint8)
        self.hits = np.full((self.n, self.n, self.nz), 0, np.uint8)  # frames whose returns landed in a voxel
        self._clear = None  # the window's clear columns (its border blocked), as the frame left them: _update
        self._rim = None  # (lower, upper) corners (k, 2), in window columns, of the blocked squares beside a clear one
        self._read = None  # (xi, distance's answer): the barrier, the step guard and a trial's log read the same point
        self._offset = (0, 0)  # the window's first column
        self._ray_key, self._ray_cache, self._fan = None, None, None  # (shape, K), each pixel's ray, a fan of them: _rays

    @property
    def nbytes(self) -> int:
        """What the memory holds: its voxels' states and hit counts, and the window last read."""
        window = 0 if self._clear is None else self._clear.nbytes + 2 * self._rim[0].nbytes
        return self.state.nbytes + self.hits.nbytes + window

    def _place(self, xy) -> None:
        if self.corner is None:
            self.corner = np.asarray(xy, float) - self.half
            self._off = np.array([self.corner[0] / self.cell, self.corner[1] / self.cell, self.floor_band / self.layer])

    # -- feeding -------------------------------------------------------------------------------
    def integrate(self, depth: np.ndarray, pose: np.ndarray, K: np.ndarray) -> None:
        """One depth frame (metres, 0 where none) from camera-to-world `pose` with intrinsics K."""
        depth, far = kernels.clean(depth)
        rays, norm = self._rays(depth.shape, K)
        s = self.stride or max(1, int(round(math.sqrt(depth.size / RAYS_PER_FRAME))))
        R, C = pose[:3, :3], pose[:3, 3]
        camera = self.frame.to_plane(C[None])[0]
        self._place(camera)
        sigma = self.noise.expected_std(depth).astype(np.float32, copy=False) if self.noise is not None else np.zeros_like(depth)
        limit = np.empty_like(depth)
        around = _neighbourhood(depth, far)
        returns, was_free = self._returns(C, R, depth, around, rays, norm, sigma, s, limit)  # was_free: before this frame's rays
        self._carve(limit, pose, K)
        self._hit(returns, was_free)
        self._update(camera)

    def _rays(self, shape, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Each pixel's ray per unit depth, camera frame (h, w, 3), and its length (h, w): the
        same for every frame of a camera, so kept."""
        key = (shape, K.tobytes())
        if self._ray_key != key:
            v, u = np.mgrid[0 : shape[0], 0 : shape[1]]
            rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones(shape)], -1).astype(np.float32)
            self._ray_key, self._ray_cache = key, (rays, np.linalg.norm(rays, axis=-1))
            fan = rays[np.linspace(0, shape[0] - 1, 9).astype(int)][:, np.linspace(0, shape[1] - 1, 9).astype(int)]
            fan = fan.reshape(-1, 3).astype(np.float64)
            self._fan = fan / np.linalg.norm(fan, axis=1, keepdims=True)  # unit rays over the image, for _carve's frustum
        return self._ray_cache

    def _carve(self, limit: np.ndarray, pose: np.ndarray, K: np.ndarray) -> None:
        """Mark free every voxel of the band whose centre the frame shows free: it projects onto
        a pixel whose ray is free past it (`limit`: the depth along the optical axis up to which
        it is, at most CARVE_RANGE_M along the ray; 0 where the pixel shows nothing). Projective,
        as a TSDF integrates: a layer's centres lie on a plane, which a homography maps onto the
        image, so every voxel in view reads its own pixel of `limit`, however far apart the rays
        are there (seen_kernels.carve). Only the columns under the frustum (the bounding box of
        its rays to CARVE_RANGE_M, two columns to spare) are read."""
        f = self.frame
        kernels.carve(
            self.state, limit, pose[:3, :3], pose[:3, 3], K, self._fan, CARVE_RANGE_M, self.corner, self.cell,
            f.origin, f.e1, f.e2, f.up, self.heights,
        )  # fmt: skip

    def _returns(self, C, R, depth, around, rays, norm, sigma, stride, limit) -> tuple[np.ndarray, np.ndarray]:
        """Flat indices of the voxels that this frame's returns (the pixels with a reading that is
        not an edge, judged on `around`: _neighbourhood; every `stride`-th row and column;
        camera-to-world R, C) land in, above the floor band and up to a cell over the band's top
        (a voxel as often as returns land in it: _hit counts it once), and whether each was free
        before the frame. Fills `limit`: each good pixel's free depth along the optical axis,
        GUARD_M and 3 sigma short of its return and at most CARVE_RANGE_M along its ray; 0
        elsewhere. In float32: a voxel index to 1e-4 of a cell in a 32 m square."""
        return kernels.frame_pixels(
            depth, *around, rays, norm, sigma, R, C, self._to_cells, self.frame.origin, self._off, stride, self._consts,
            self.n, self.state.reshape(-1), limit,
        )  # fmt: skip

    def _hit(self, flat: np.ndarray, was_free: np.ndarray) -> None:
        """A return makes a voxel occupied once HITS_TO_OCCUPY frames put one there. Until then a
        voxel earlier frames showed free stays free (one frame's return in seen space is a noise
        tail or an edge pixel that took its neighbour's depth; a surface returns every frame), and
        any other stays unknown, whatever this frame's rays carved."""
        kernels.hit(self.hits.reshape(-1), self.state.reshape(-1), flat, was_free, HITS_TO_OCCUPY)

    def clear_pad(self, xy, forward, half_width: float, length: float, radius: float) -> None:
        """Take the columns of the start pad (in_pad) as seen free, not the occupied voxels: the
        ground the robot stands on, and the strip it drives onto first, which its camera cannot
        see from there."""
        self._place(xy)
        inside = in_pad(self.column_centres(), xy, forward, half_width, length, radius)
        col = self.state[inside]
        self.state[inside] = np.where(col == OCCUPIED, OCCUPIED, FREE)
        self._update(np.asarray(xy, float))

    # -- reading -------------------------------------------------------------------------------
    def column_centres(self) -> np.ndarray:
        """Planar centres of every column, (n, n, 2), indexed as the grid."""
        c = (np.arange(self.n) + 0.5) * self.cell
        gx, gy = np.meshgrid(self.corner[0] + c, self.corner[1] + c, indexing="ij")
        return np.stack([gx, gy], -1)

    def columns_clear(self, state=None) -> np.ndarray:
        """Columns free at every layer, and their eight neighbours too: a ray that crosses part of
        a voxel does not show all of it free, and a surface seen at a grazing angle puts too few
        returns on the grid to mark every column it passes through."""
        return self._clear_u8(self.state if state is None else state).astype(bool)

    def _clear_u8(self, state: np.ndarray) -> np.ndarray:
        """columns_clear as uint8 1 or 0, which OpenCV and the kernels take."""
        return kernels.clear_columns(state)

    def region_of(self, xy) -> np.ndarray:
        """The clear columns (columns_clear) joined to the column at planar xy through clear
        columns, 8-connected: where a body kept in clear columns can go from there while the
        memory stays as it is. All False when that column is not clear."""
        from rnbf_cli.opencv import cv2

        clear = self._clear_u8(self.state)
        i, j = (int(v) for v in np.floor((np.asarray(xy, float) - self.corner) / self.cell))
        if not (0 <= i < self.n and 0 <= j < self.n) or not clear[i, j]:
            return np.zeros(clear.shape, bool)
        _, labels = cv2.connectedComponents(clear, connectivity=8)
        return labels == labels[i, j]

    def _update(self, centre) -> None:
        """The clear columns of the WINDOW_M square around `centre` (what the controller reads
        until the next frame), its border taken as blocked: beyond it nothing is known. Of the
        blocked columns only the rim is kept, those beside a clear one: from a point in a clear
        column the nearest blocked square is always on it (a blocked square with no clear
        neighbour has one beside it as near or nearer, on the point's side)."""
        w = int(round(WINDOW_M / 2 / self.cell))
        ci, cj = (int(v) for v in np.floor((np.asarray(centre) - self.corner) / self.cell))
        i0, i1, j0, j1 = max(ci - w, 0), min(ci + w, self.n), max(cj - w, 0), min(cj + w, self.n)
        clear = self._clear_u8(self.state[i0:i1, j0:j1])
        lo = kernels.close_window(clear)  # the border blocked; the blocked columns beside a clear one, (i, j)
        self._rim, self._clear, self._offset, self._read = (lo, lo + 1.0), clear, (i0, j0), None

    def distance(self, xi) -> tuple[float, np.ndarray]:
        """The exact planar distance from xi to the nearest square of a column not clear in the
        window, and its gradient (the unit vector from that square's nearest point); 0 and no
        gradient in a column not clear, off the window, or before the first frame. The last
        point's answer is kept until the next frame (callers must not modify the gradient)."""
        if self._clear is None:
            return 0.0, np.zeros(2)
        key = (float(xi[0]), float(xi[1]))
        if self._read is not None and self._read[0] == key:
            return self._read[1]
        g = (np.asarray(key) - self.corner) / self.cell - np.asarray(self._offset)  # column (i, j): [i, i+1) x [j, j+1)
        i, j = int(math.floor(g[0])), int(math.floor(g[1]))
        if not (0 <= i < self._clear.shape[0] and 0 <= j < self._clear.shape[1]) or not self._clear[i, j]:
            out = (0.0, np.zeros(2))
        else:
            away = g - np.clip(g, *self._rim)  # from each rim square's nearest point
            sq = np.einsum("ij,ij->i", away, away)
            k = int(np.argmin(sq))
            d = math.sqrt(float(sq[k]))
            out = (d * self.cell, (away[k] / d if d > 0 else np.zeros(2)))
        self._read = (key, out)
        return out


def edges(depth: np.ndarray, jump: float = EDGE_JUMP, step: float = STEP_JUMP) -> np.ndarray:
    """Pixels the memory leaves out: flying pixels, depths far from the median of their 3 x 3
    neighbourhood (by more than 5 cm plus `jump` of the depth), and the pixels at a depth step,
    whose 3 x 3 neighbourhood spans more than 5 cm plus `step` of their own depth. A sensor puts
    values between the near and the far surface at a step, and shifts a pixel's depth onto its
    neighbour's: along the step such pixels come in runs that fool the median, and they repeat
    frame after frame. As hits they are obstacles in free space; as rays they would carve the
    near surface's rim. A slanted surface (the floor at a grazing angle) changes steadily and
    keeps its pixels. `depth`: float32 metres, 0 where none (no NaN), as integrate cleans it."""
    med, hi, lo = _neighbourhood(depth, kernels.clean(depth)[1])
    return kernels.edge_mask(depth, med, hi, lo, np.float32(jump), np.float32(step))


def _neighbourhood(depth: np.ndarray, far: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each pixel's 3 x 3 median, maximum and minimum reading (`far`: the depth with 1e6 where
    it has none: no reading is no neighbour), as edges judges them."""
    from rnbf_cli.opencv import cv2

    return cv2.medianBlur(depth, 3), cv2.dilate(depth, _SQUARE), cv2.erode(far, _SQUARE)


def in_pad(pts: np.ndarray, xy, forward, half_width: float, length: float, radius: float) -> np.ndarray:
    """Whether planar points (..., 2) lie in the start pad: the disc of `radius` about xy (the
    robot's body), or the rectangle from xy to `length` ahead of it along `forward`,
    `half_width` either side. Nothing behind the body: the robot never reverses, so it sees
    what lies behind it before it goes there."""
    f = np.asarray(forward, float) / np.linalg.norm(forward)
    d = pts - np.asarray(xy, float)
    along, side = d @ f, d @ np.array([-f[1], f[0]])
    strip = (along >= 0.0) & (along <= length) & (np.abs(side) <= half_width)
    return strip | (np.linalg.norm(d, axis=-1) <= radius)


def band_top(robot_height: float, camera_height: float, radius: float, margin: float) -> float:
    """The top of the height band the memory must cover. The point barrier at the camera keeps the
    true distance there at least radius + margin, so nothing lies inside the cylinder within
    sqrt((radius + margin)^2 - radius^2) of the camera's height: when that slab reaches the
    robot's top the memory stops below it (rays above a forward camera's horizon mostly return
    nothing, and would leave that layer unknown)."""
    cover = math.sqrt(max((radius + margin) ** 2 - radius**2, 0.0))
    return camera_height - cover if camera_height + cover >= robot_height else robot_height


class SeenBarrier:
    """The robot's body against the memory, and the field at the camera: h is the smaller of
    (distance to space not seen free - radius - margin) and the point barrier's, with the
    gradient of the smaller. Sound where the memory is right (a static scene, frames and poses
    as recorded) and the field at the camera a true distance (band_top); the field adds the
    smooth gradient of what the camera faces."""

    def __init__(self, memory: SeenSpace, point, body):
        self.memory, self.point, self.body = memory, point, body  # body: the robot's BodyBarrier, its shape
        self.memory_binds = False  # whether the last h was the memory's (the certified term)

    def __call__(self, field, xi) -> tuple[float, np.ndarray]:
        dm, gm = self.memory.distance(xi)
        hm = dm - self.body.radius - self.body.margin
        hp, gp = self.point(field, xi)
        self.memory_binds = hm <= hp
        return (hm, gm) if self.memory_binds else (hp, gp)

    def certified(self, xi) -> tuple[float, np.ndarray]:
        """How far the body at planar xi is from space not seen free, and its gradient: a lower
        bound on its true clearance in the band, exact and 1-Lipschitz (SafetyFilter's guard)."""
        d, g = self.memory.distance(xi)
        return d - self.body.radius, g
