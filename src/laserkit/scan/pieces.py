"""Pieces on the belt: segmentation of a height map and the measurement of each piece.

Output convention (DESIGN.md): centre = footprint centroid (x, y) in the belt frame at frame 0
and z = half the height; orientation = the long axis from belt x, counter-clockwise about z, in
(-90, 90] degrees; length >= width.

Two chains, run on the same scans by ``benchmarks/bench_scan.py``:

``"paper"`` -- the published chain: the height map rescaled to [0, 255] (holes as 0), dilated
then eroded (closing, 5x5), thresholded (at ``min_height_mm``), one piece per connected
component, its gravity centre (image moments), the edges of the binary piece (Canny) and the
Hough transform (1 cell, 1 degree): the strongest line gives the orientation, the outermost lines
parallel and perpendicular to it bound the piece and give length and width; height = the
highest cell.

``"better"`` (default):

* segmentation that separates touching pieces: the foreground (cells more than
  ``min_height_mm`` above the belt, small holes closed) is cut along height jumps (neighbouring
  cells differing by more than ``jump_mm``): pieces of different heights come apart. Where a
  part is not convex (solidity < 0.92) it is split at its necks by thresholding its distance
  transform at increasing levels (the level that gives the most parts of at least
  ``min_core_mm2``): pieces of the same height touching at a corner or along part of an edge.
  Every foreground cell then goes to the nearest of these cores (OpenCV's labelled distance
  transform), and parts smaller than ``min_area_mm2`` are dropped;
* height: the median of the cells at least 2 cells inside the outline (robust to the edges'
  mixed cells and to stray points);
* footprint: the cells nearer to this piece's height than to the belt's (z > H/2) or to a
  touching neighbour's height -- the outline at half height;
* outline with sub-cell edges: a boundary point between each inside cell and its outside
  4-neighbour, placed by the two cells' coverage (their heights as fractions of the step,
  ``e = (f_in + f_out) c - c/2``; the midpoint when the cells are pure or the outside is a hole);
* a rectangle fitted to the boundary points: sides assigned from the minimum-area rectangle
  (``cv2.minAreaRect``), corners left out, one common direction for the four sides by total
  least squares (the two perpendicular pairs rotated onto each other), iterated with outlier
  rejection; its centre, sides and direction give centre, length, width, orientation. Sides
  with too few points (hidden) keep the minimum-area rectangle's;
* area = inside cells x cell area, volume = sum of their heights x cell area.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from laserkit.errors import InputError
from laserkit.scan.heightmap import HeightMap

__all__ = ["Piece", "segment_pieces", "measure_pieces", "find_pieces", "paper_pieces", "METHODS",
           "wrap_orientation"]

METHODS = ("better", "paper")


def wrap_orientation(angle_rad: float) -> float:
    """An axis direction (mod pi) as an angle in (-pi/2, pi/2]."""
    a = (float(angle_rad) + np.pi / 2) % np.pi - np.pi / 2
    return a + np.pi if a <= -np.pi / 2 + 1e-15 else a


@dataclass(frozen=True)
class Piece:
    """A piece measured on the belt.

    Attributes
    ----------
    center_mm : ndarray, shape (3,)
        Footprint centre (x, y) and half the height (z), belt frame at frame 0, mm.
    orientation_rad : float
        Long axis from belt x, counter-clockwise about z, in (-pi/2, pi/2].
    length_mm, width_mm : float
        Footprint sides, length >= width.
    height_mm : float
        Top above the belt.
    area_mm2 : float
        Footprint area (cells).
    volume_mm3 : float
        Volume above the belt (cells).
    corners_mm : ndarray, shape (4, 2)
        Corners of the fitted footprint rectangle (x, y), counter-clockwise.
    label : int
        Label in the segmentation (``ScanResult.labels``).
    occluded_fraction : float
        Share of the outline that borders cells without data (occlusion): above ~0.3 a side was
        hidden and its position is less certain.
    method : str
    at_border : bool
        The piece reaches the edge of the scanned area (the first or last frame, or the side of
        the field of view): it was not seen whole and its measures are not to be trusted.
    """

    center_mm: NDArray[np.float64]
    orientation_rad: float
    length_mm: float
    width_mm: float
    height_mm: float
    area_mm2: float
    volume_mm3: float
    corners_mm: NDArray[np.float64] = field(default_factory=lambda: np.zeros((4, 2)))
    label: int = 0
    occluded_fraction: float = 0.0
    method: str = "better"
    at_border: bool = False

    def __post_init__(self) -> None:
        c = np.asarray(self.center_mm, np.float64).reshape(-1)
        if c.shape != (3,) or not np.all(np.isfinite(c)):
            raise InputError(f"Piece.center_mm: expected 3 finite values, got {self.center_mm!r}")
        for key in ("orientation_rad", "length_mm", "width_mm", "height_mm", "area_mm2", "volume_mm3"):
            v = float(getattr(self, key))
            if not np.isfinite(v):
                raise InputError(f"Piece.{key}: not finite ({v})")
            object.__setattr__(self, key, v)
        if self.width_mm > self.length_mm + 1e-9:
            raise InputError(f"Piece: length_mm {self.length_mm} < width_mm {self.width_mm}")
        if not -np.pi / 2 < self.orientation_rad <= np.pi / 2 + 1e-12:
            raise InputError(f"Piece.orientation_rad must be in (-pi/2, pi/2], got {self.orientation_rad}")
        c.setflags(write=False)
        object.__setattr__(self, "center_mm", c)
        object.__setattr__(self, "corners_mm", np.asarray(self.corners_mm, np.float64).reshape(4, 2))

    @property
    def orientation_deg(self) -> float:
        return float(np.degrees(self.orientation_rad))

    def to_dict(self) -> dict[str, Any]:
        """The JSON form of ``laserkit scan`` (degrees at the edge)."""
        return {"center_mm": [float(v) for v in self.center_mm], "orientation_deg": self.orientation_deg,
                "length_mm": self.length_mm, "width_mm": self.width_mm, "height_mm": self.height_mm,
                "area_mm2": self.area_mm2, "volume_mm3": self.volume_mm3,
                "corners_mm": [[float(a), float(b)] for a, b in self.corners_mm],
                "occluded_fraction": self.occluded_fraction, "label": self.label, "at_border": self.at_border}


# ---------------------------------------------------------------------------------- segmentation
def _foreground(hm: HeightMap, min_height_mm: float) -> NDArray[np.bool_]:
    import cv2

    fg = hm.valid & (np.nan_to_num(hm.z_mm, nan=-np.inf) > min_height_mm)
    # Close small holes inside the tops (a missing stripe, a dropped frame): not a boundary.
    closed = cv2.morphologyEx(fg.astype(np.uint8), cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8)).astype(bool)
    return closed & (fg | ~hm.valid)


def _jumps(hm: HeightMap, jump_mm: float) -> NDArray[np.bool_]:
    z = hm.z_mm
    j = np.zeros(z.shape, bool)
    with np.errstate(invalid="ignore"):
        dy = np.abs(np.diff(z, axis=0)) > jump_mm
        dx = np.abs(np.diff(z, axis=1)) > jump_mm
    j[:-1] |= dy
    j[1:] |= dy
    j[:, :-1] |= dx
    j[:, 1:] |= dx
    return j


def _split_necks(part: NDArray[np.uint8], cell_mm: float, min_core_cells: int) -> list[NDArray[np.bool_]]:
    import cv2

    dist = cv2.distanceTransform(part, cv2.DIST_L2, 5) * cell_mm
    best: list[NDArray[np.bool_]] = [part.astype(bool)]
    top = float(dist.max())
    for level in np.arange(1.0, top, max(0.5, 2 * cell_mm)):
        n, lab, stats, _ = cv2.connectedComponentsWithStats((dist > level).astype(np.uint8), connectivity=8)
        keep = [k for k in range(1, n) if stats[k, cv2.CC_STAT_AREA] >= min_core_cells]
        if len(keep) > len(best):
            best = [lab == k for k in keep]
    return best


def segment_pieces(
    hm: HeightMap,
    *,
    min_height_mm: float = 2.0,
    jump_mm: float = 2.0,
    min_area_mm2: float = 60.0,
    min_core_mm2: float = 12.0,
    solidity: float = 0.92,
) -> tuple[NDArray[np.int32], int]:
    """Label the pieces of a height map, separating touching ones (see the module docstring).

    Returns
    -------
    labels : ndarray of int32, shape (ny, nx)
        0 for the belt and holes, 1..n for the pieces.
    n : int
    """
    import cv2

    fg = _foreground(hm, min_height_mm)
    core = fg & ~_jumps(hm, jump_mm) & hm.valid
    core = cv2.erode(core.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    min_core_cells = max(4, int(min_core_mm2 / hm.cell_mm**2))
    n, lab, stats, _ = cv2.connectedComponentsWithStats(core.astype(np.uint8), connectivity=8)
    markers = np.zeros(hm.shape, np.int32)
    m = 0
    for k in range(1, n):
        if stats[k, cv2.CC_STAT_AREA] < min_core_cells:
            continue
        x, y, w, h = (int(stats[k, i]) for i in (cv2.CC_STAT_LEFT, cv2.CC_STAT_TOP, cv2.CC_STAT_WIDTH,
                                                   cv2.CC_STAT_HEIGHT))
        sub = np.zeros((h + 2, w + 2), np.uint8)
        sub[1:-1, 1:-1] = lab[y:y + h, x:x + w] == k
        cnts, _ = cv2.findContours(sub, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        hull_area = cv2.contourArea(cv2.convexHull(np.concatenate(cnts)))
        # Solidity of the outline: cells missing inside the top (no stripe point there) are not necks.
        outline = np.zeros_like(sub)
        cv2.drawContours(outline, cnts, -1, 1, thickness=-1)
        parts = [sub.astype(bool)]
        if hull_area > 0 and np.count_nonzero(outline) / hull_area < solidity:
            parts = _split_necks(sub, hm.cell_mm, min_core_cells)
        for p in parts:
            m += 1
            markers[y:y + h, x:x + w][p[1:-1, 1:-1]] = m
    if m == 0:
        return np.zeros(hm.shape, np.int32), 0
    # Every foreground cell to the nearest core (Euclidean): labelled distance transform of the
    # non-core cells; DIST_LABEL_PIXEL labels each core pixel, mapped back to its core.
    src = (markers == 0).astype(np.uint8)
    _, nearest = cv2.distanceTransformWithLabels(src, cv2.DIST_L2, 5, labelType=cv2.DIST_LABEL_PIXEL)
    zero_r, zero_c = np.nonzero(markers > 0)
    # OpenCV numbers the zero pixels 1.. in row-major scan order.
    lut = np.zeros(zero_r.size + 1, np.int32)
    lut[1:] = markers[zero_r, zero_c]
    labels = np.where(fg, lut[nearest], 0).astype(np.int32)
    # Drop small parts and renumber.
    areas = np.bincount(labels.ravel(), minlength=m + 1) * hm.cell_mm**2
    keep = np.flatnonzero(areas >= min_area_mm2)
    keep = keep[keep > 0]
    remap = np.zeros(m + 1, np.int32)
    remap[keep] = np.arange(1, keep.size + 1)
    return remap[labels], int(keep.size)


# ---------------------------------------------------------------------------------- better chain
def _piece_height(hm: HeightMap, mask: NDArray[np.bool_]) -> float:
    import cv2

    inner = cv2.erode(mask.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool) & hm.valid & ~hm.filled
    z = hm.z_mm[inner] if inner.sum() >= 5 else hm.z_mm[mask & hm.valid]
    return float(np.median(z))


def _rect_fit(pts: NDArray[np.float64], theta0: float, center0: NDArray[np.float64], size0: NDArray[np.float64],
              cell: float, iters: int = 3) -> tuple[float, NDArray[np.float64], NDArray[np.float64]]:
    """Rectangle (direction, centre, (size along u, size along v)) fitted to boundary points."""
    theta, c, size = theta0, center0.copy(), size0.copy()
    for _ in range(iters):
        u = np.array([np.cos(theta), np.sin(theta)])
        v = np.array([-np.sin(theta), np.cos(theta)])
        q = pts - c
        a, b = q @ u, q @ v
        ha, hb = size / 2
        # Side of each point: the nearer of the four side lines; leave out points near the corners.
        da = np.abs(np.abs(a) - ha)
        db = np.abs(np.abs(b) - hb)
        on_a = (da < db) & (np.abs(b) < hb - 2 * cell)
        on_b = (db <= da) & (np.abs(a) < ha - 2 * cell)
        sides = [(on_a & (a > 0), 0), (on_a & (a < 0), 0), (on_b & (b > 0), 1), (on_b & (b < 0), 1)]
        # Outliers: more than 3 cells off the current side.
        good = [(m & ((da if k == 0 else db) < 3 * cell), k) for m, k in sides]
        counts = [int(m.sum()) for m, _ in good]
        if min(counts) < 3:
            break
        d_all = []
        for m, k in good:
            d = pts[m] - pts[m].mean(axis=0)
            d_all.append(d if k == 0 else np.column_stack([d[:, 1], -d[:, 0]]))
        D = np.concatenate(d_all)
        w, vecs = np.linalg.eigh(D.T @ D)
        n = vecs[:, 0]  # normal of the a-sides (along u)
        th = float(np.arctan2(n[1], n[0]))
        # Keep the direction nearest the previous one (mod pi).
        th = theta + ((th - theta + np.pi / 2) % np.pi - np.pi / 2)
        theta = th
        u = np.array([np.cos(theta), np.sin(theta)])
        v = np.array([-np.sin(theta), np.cos(theta)])
        offs = [float(np.mean(pts[m] @ (u if k == 0 else v))) for m, k in good]
        size = np.array([offs[0] - offs[1], offs[2] - offs[3]])
        c = 0.5 * (offs[0] + offs[1]) * u + 0.5 * (offs[2] + offs[3]) * v
    return theta, c, size


def _boundary_points(hm: HeightMap, inside: NDArray[np.bool_], cov: NDArray[np.float64], r0: int, c0: int
                     ) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Sub-cell boundary points between inside cells and their outside 4-neighbours (in a window
    whose top-left cell is (r0, c0)), and whether the outside cell is a hole."""
    h, w = inside.shape
    valid = hm.valid[r0:r0 + h, c0:c0 + w]
    pad_in = np.pad(inside, 1, constant_values=False)
    pad_valid = np.pad(valid, 1, constant_values=False)
    pad_cov = np.pad(cov, 1, constant_values=0.0)
    pts, hole = [], []
    for dr, dc in ((0, 1), (0, -1), (1, 0), (-1, 0)):
        nb_in = pad_in[1 + dr:1 + dr + h, 1 + dc:1 + dc + w]
        rr, cc = np.nonzero(inside & ~nb_in)
        out_valid = pad_valid[1 + rr + dr, 1 + cc + dc]
        f_out = np.where(out_valid, pad_cov[1 + rr + dr, 1 + cc + dc], 0.0)
        # Edge position from the inside cell's centre, in cells: (f_in + f_out) - 1/2.
        e = np.clip(cov[rr, cc] + f_out, 0.5, 1.5) - 0.5
        pts.append(hm.xy_of(r0 + rr + dr * e, c0 + cc + dc * e))
        hole.append(~out_valid)
    return np.concatenate(pts), np.concatenate(hole)


def _measure_better(hm: HeightMap, labels: NDArray[np.int32], k: int, heights: dict[int, float]) -> Piece | None:
    import cv2

    rows, cols = np.nonzero(labels == k)
    pad = 4
    r0, r1 = max(rows.min() - pad, 0), min(rows.max() + pad + 1, hm.shape[0])
    c0, c1 = max(cols.min() - pad, 0), min(cols.max() + pad + 1, hm.shape[1])
    lab = labels[r0:r1, c0:c1]
    z = hm.z_mm[r0:r1, c0:c1]
    valid = hm.valid[r0:r1, c0:c1]
    mine = lab == k
    H = heights[k]
    near = cv2.dilate(mine.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    zz = np.where(valid, z, -np.inf)
    inside = near & valid & (zz > H / 2)
    # Cells of a touching neighbour: this piece's only if nearer to its height.
    other = (lab > 0) & ~mine
    if other.any():
        oh = np.zeros(z.shape)
        for j in np.unique(lab[other]):
            oh[lab == j] = heights.get(int(j), 0.0)
        inside &= ~other | (np.abs(zz - H) < np.abs(zz - oh))
    # Keep the component that holds most of this piece's cells.
    n, cl, stats, _ = cv2.connectedComponentsWithStats(inside.astype(np.uint8), connectivity=4)
    if n < 2:
        return None
    best = 1 + int(np.argmax([np.count_nonzero((cl == i) & mine) for i in range(1, n)]))
    inside = cl == best
    # Coverage of each cell: its height between the reference below (belt or lower neighbour) and H.
    base = np.where(other & (oh < H), oh, 0.0) if other.any() else np.zeros(z.shape)
    cov = np.clip((np.where(valid, z, 0.0) - base) / np.maximum(H - base, 1e-6), 0.0, 1.0)
    cov = np.where(inside, np.maximum(cov, 0.5), np.minimum(cov, 0.5))
    pts, hole = _boundary_points(hm, inside, cov, r0, c0)
    rr, cc = np.nonzero(inside)
    centres = hm.xy_of(r0 + rr, c0 + cc).astype(np.float32)
    (cx, cy), (w, h), ang = cv2.minAreaRect(centres)
    th0 = np.radians(ang)
    size0 = np.array([w + hm.cell_mm, h + hm.cell_mm])
    theta, ctr, size = _rect_fit(pts, th0, np.array([cx, cy]), size0, hm.cell_mm)
    L, W, orient = float(size[0]), float(size[1]), theta
    if W > L:
        L, W, orient = W, L, theta + np.pi / 2
    u = np.array([np.cos(orient), np.sin(orient)])
    v = np.array([-np.sin(orient), np.cos(orient)])
    corners = np.array([ctr - L / 2 * u - W / 2 * v, ctr + L / 2 * u - W / 2 * v,
                        ctr + L / 2 * u + W / 2 * v, ctr - L / 2 * u + W / 2 * v])
    area = float(inside.sum()) * hm.cell_mm**2
    vol = float(np.sum(np.where(valid, z, H)[inside])) * hm.cell_mm**2
    return Piece(np.array([ctr[0], ctr[1], H / 2]), wrap_orientation(orient), L, W, H, area, vol, corners, k,
                 float(hole.mean()) if hole.size else 0.0, "better")


# ---------------------------------------------------------------------------------- paper chain
def _rescaled(hm: HeightMap) -> tuple[NDArray[np.uint8], float]:
    z = np.where(hm.valid, np.maximum(hm.z_mm, 0.0), 0.0)
    zmax = float(z.max()) if z.size else 0.0
    scale = 255.0 / zmax if zmax > 0 else 1.0
    return np.clip(np.round(z * scale), 0, 255).astype(np.uint8), scale


def _paper_measure(hm: HeightMap, mask: NDArray[np.bool_], label: int) -> Piece | None:
    import cv2

    m8 = mask.astype(np.uint8)
    mom = cv2.moments(m8, binaryImage=True)
    if mom["m00"] <= 0:
        return None
    gc = np.array([mom["m10"] / mom["m00"], mom["m01"] / mom["m00"]])  # (col, row)
    edges = cv2.Canny(m8 * 255, 50, 150)
    rows, cols = np.nonzero(mask)
    cell = hm.cell_mm
    # Hough accumulator threshold: a fifth of the piece's smaller extent (in cells).
    small = min(rows.max() - rows.min(), cols.max() - cols.min()) + 1
    lines = cv2.HoughLines(edges, 1, np.pi / 180, max(8, int(0.2 * small)))
    if lines is None:
        return None
    rho, th = lines[:, 0, 0].astype(np.float64), lines[:, 0, 1].astype(np.float64)

    def same_dir(t: float) -> NDArray[np.bool_]:
        return np.abs(((th - t) + np.pi / 2) % np.pi - np.pi / 2) < np.radians(2.0)

    def signed_rho(t: float, sel: NDArray[np.bool_]) -> NDArray[np.float64]:
        # A line (rho, theta) is also (-rho, theta - pi): express the family with normal t.
        flip = np.abs(((th[sel] - t) + np.pi) % (2 * np.pi) - np.pi) > np.pi / 2
        return np.where(flip, -rho[sel], rho[sel])

    def bounding_pair(t: float) -> float | None:
        """Distance between the strongest line of direction t and the strongest one parallel to it
        on the other side of the piece (lines come sorted by votes)."""
        sel = same_dir(t)
        if not sel.any():
            return None
        r = signed_rho(t, sel)
        far = np.flatnonzero(np.abs(r - r[0]) > 0.3 * small)
        return float(abs(r[far[0]] - r[0])) if far.size else None

    th0 = float(th[0])  # the strongest line: one side of the piece
    d1 = bounding_pair(th0)
    d2 = bounding_pair(th0 + np.pi / 2)
    xy = np.column_stack([cols, rows]).astype(np.float64)
    if d1 is None:  # no opposite side found: the mask's extent along the normal
        d1 = float(np.ptp(xy @ np.array([np.cos(th0), np.sin(th0)])))
    if d2 is None:
        d2 = float(np.ptp(xy @ np.array([-np.sin(th0), np.cos(th0)])))
    # Canny marks the boundary cells' centres: the piece reaches half a cell beyond on each side.
    d1, d2 = d1 + 1.0, d2 + 1.0
    # The line with normal angle th0 runs along th0 + 90 deg (image x = column, y = row, as belt
    # x and y); d1 is the size along th0, d2 along the line.
    L, W, orient = d2 * cell, d1 * cell, th0 + np.pi / 2
    if W > L:
        L, W, orient = W, L, th0
    ctr = hm.xy_of([gc[1]], [gc[0]])[0]
    H = float(np.max(hm.z_mm[mask & hm.valid])) if np.any(mask & hm.valid) else 0.0
    area = float(mask.sum()) * cell**2
    vol = float(np.sum(np.where(mask & hm.valid, hm.z_mm, 0.0))) * cell**2
    u = np.array([np.cos(orient), np.sin(orient)])
    v = np.array([-np.sin(orient), np.cos(orient)])
    corners = np.array([ctr - L / 2 * u - W / 2 * v, ctr + L / 2 * u - W / 2 * v,
                        ctr + L / 2 * u + W / 2 * v, ctr - L / 2 * u + W / 2 * v])
    return Piece(np.array([ctr[0], ctr[1], H / 2]), wrap_orientation(orient), L, W, H, area, vol, corners, label,
                 0.0, "paper")


def paper_pieces(hm: HeightMap, *, min_height_mm: float = 2.0, min_area_mm2: float = 60.0,
                 labels: NDArray[np.int32] | None = None) -> tuple[list[Piece], NDArray[np.int32]]:
    """The published chain (module docstring), with its own segmentation (threshold and connected
    components: touching pieces stay one) unless ``labels`` are given.

    Returns
    -------
    pieces : list of Piece
    labels : ndarray of int32, shape (ny, nx)
    """
    import cv2

    img, scale = _rescaled(hm)
    k5 = np.ones((5, 5), np.uint8)
    closed = cv2.erode(cv2.dilate(img, k5), k5)
    if labels is None:
        thr = int(np.clip(round(min_height_mm * scale), 1, 254))
        _, binary = cv2.threshold(closed, thr, 1, cv2.THRESH_BINARY)
        n, labels, stats, _ = cv2.connectedComponentsWithStats(binary, connectivity=8)
        small = stats[:, cv2.CC_STAT_AREA] * hm.cell_mm**2 < min_area_mm2
        small[0] = True
        keep = np.flatnonzero(~small)
        remap = np.zeros(n, np.int32)
        remap[keep] = np.arange(1, keep.size + 1)
        labels = remap[labels]
    out = []
    for k in range(1, int(labels.max()) + 1):
        p = _paper_measure(hm, labels == k, k)
        if p is not None:
            out.append(p)
    return out, labels.astype(np.int32)


# ---------------------------------------------------------------------------------- entry points
def _border_labels(hm: HeightMap, labels: NDArray[np.int32], margin: int = 2) -> set[int]:
    """Labels within ``margin`` cells of the map's edge: pieces cut by the first or last frame (or
    by the side of the field of view at belt level; the pipeline also checks the side at each
    piece's own height)."""
    ny, nx = hm.shape
    edge = np.zeros(hm.shape, bool)
    edge[:margin], edge[-margin:], edge[:, :margin], edge[:, -margin:] = True, True, True, True
    return {int(v) for v in np.unique(labels[edge]) if v > 0}


def _mark_border(hm: HeightMap, labels: NDArray[np.int32], pieces: list[Piece]) -> list[Piece]:
    from dataclasses import replace

    border = _border_labels(hm, labels)
    return [replace(p, at_border=True) if p.label in border else p for p in pieces]



def measure_pieces(hm: HeightMap, labels: NDArray[np.int32], method: str = "better") -> list[Piece]:
    """Measure every labelled piece with the given chain (``"better"`` or ``"paper"``)."""
    if method not in METHODS:
        raise InputError(f"method: expected one of {list(METHODS)}, got {method!r}")
    if np.shape(labels) != hm.shape:
        raise InputError(f"labels: expected shape {hm.shape}, got {np.shape(labels)}")
    n = int(labels.max()) if labels.size else 0
    if method == "paper":
        return _mark_border(hm, labels, paper_pieces(hm, labels=labels)[0])
    heights = {k: _piece_height(hm, labels == k) for k in range(1, n + 1)}
    out = []
    for k in range(1, n + 1):
        p = _measure_better(hm, labels, k, heights)
        if p is not None:
            out.append(p)
    return _mark_border(hm, labels, out)


def find_pieces(hm: HeightMap, method: str = "better", *, min_height_mm: float = 2.0, min_area_mm2: float = 60.0,
                jump_mm: float = 2.0) -> tuple[list[Piece], NDArray[np.int32]]:
    """Segment and measure: ``"better"`` (:func:`segment_pieces` + rectangle fit) or ``"paper"``
    (its own threshold segmentation and the Hough chain).

    Returns
    -------
    pieces : list of Piece
        Ordered by y then x of their centres.
    labels : ndarray of int32, shape (ny, nx)
    """
    if method not in METHODS:
        raise InputError(f"method: expected one of {list(METHODS)}, got {method!r}")
    if method == "paper":
        pieces, labels = paper_pieces(hm, min_height_mm=min_height_mm, min_area_mm2=min_area_mm2)
        pieces = _mark_border(hm, labels, pieces)
    else:
        labels, _ = segment_pieces(hm, min_height_mm=min_height_mm, min_area_mm2=min_area_mm2, jump_mm=jump_mm)
        pieces = measure_pieces(hm, labels, "better")
    pieces.sort(key=lambda p: (round(float(p.center_mm[1]), 1), float(p.center_mm[0])))
    return pieces, labels
