"""Frames -> stripe profiles -> 3D points in the belt frame, fast enough for 1000-frame scans.

Two steps, both vectorised over all columns of a chunk of frames:

* :func:`extract_profiles`: one stripe row per column and frame. The ``"fast"`` method takes the
  brightest row of each column (inside a band of rows, see :func:`row_band`), measures the peak
  above the local background (the lower of the two flank means 5-6 px away) and refines it with
  the 3-point Gaussian (log-parabola) fit, or the plateau's centre where the peak is saturated.
  It is written here rather than calling :func:`laserkit.laser.stripes.extract_stripe_batch`
  because that extractor (candidate lists, continuity tracking, Steger refinement) costs about
  5 ms per 640x480 frame -- 5 s for a 1000-frame scan -- while a profiler sees one bright line
  per column in a known band of rows: ``"fast"`` takes 0.1-0.4 ms per frame. Its accuracy on
  FWHM 2-3 px stripes is that of the ``gaussian`` method of docs/stripes.md (about 0.015 px);
  ``method="stripes"`` uses the full extractor (``auto``) when reflections or glare need its
  candidate selection.
* :class:`SheetLUT`: the ray-plane triangulation of every pixel of the band, done once per
  (camera, sheet, camera_from_belt) and stored per integer row; a subpixel row is interpolated
  linearly between its two neighbouring rows (the error of that, under 0.001 mm, is far below the
  stripe noise: ``tests/scan/test_profiles.py``). Undistorting 640k stripe points with Newton's
  method would otherwise cost more than the rest of the scan.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from laserkit.camera.model import CameraModel
from laserkit.errors import InputError
from laserkit.geometry import Plane, Pose, intersect_rays_plane

__all__ = ["Profiles", "extract_profiles", "SheetLUT", "row_band", "relative_peak", "PROFILE_METHODS"]

PROFILE_METHODS = ("fast", "stripes")
_HALF = 6  # half-window of the fast extractor, px
_CHUNK_PIXELS = 1 << 22  # frames per chunk: about 4 Mpx


@dataclass(frozen=True, eq=False)
class Profiles:
    """Stripe rows of a stack of frames.

    Attributes
    ----------
    v_px : ndarray, shape (F, W)
        Subpixel row of the stripe in each column (full-frame rows), px; NaN where not valid.
    valid : ndarray of bool, shape (F, W)
    peak : ndarray, shape (F, W), float32
        Stripe height above the local background, DN; NaN where not valid.
    noise_dn : ndarray, shape (F,)
        Pixel noise estimate used for the threshold, DN (one estimate per chunk of frames).
    """

    v_px: NDArray[np.float64]
    valid: NDArray[np.bool_]
    peak: NDArray[np.float32]
    noise_dn: NDArray[np.float64]

    def __post_init__(self) -> None:
        s = np.shape(self.v_px)
        for key in ("valid", "peak"):
            if np.shape(getattr(self, key)) != s:
                raise InputError(f"Profiles.{key}: expected shape {s}, got {np.shape(getattr(self, key))}")


def _noise(chunk: NDArray) -> float:
    """Robust pixel noise sigma of a chunk of frames: from vertical first differences on every 16th
    column (the stripe and slow gradients hardly move the median)."""
    d = np.abs(np.diff(chunk[::4, :, ::16].astype(np.int32), axis=1)).ravel()
    if np.issubdtype(chunk.dtype, np.integer) and d.size:
        # Median of integers from their histogram, interpolated inside the median's bin.
        h = np.bincount(d)
        cum = np.cumsum(h)
        half = d.size / 2.0
        k = int(np.searchsorted(cum, half))
        below = cum[k - 1] if k > 0 else 0
        mad = k - 0.5 + (half - below) / max(h[k], 1)
    else:
        mad = float(np.median(d)) if d.size else 0.0
    return max(1.4826 * max(mad, 0.0) / np.sqrt(2.0), 0.5)


def _argmax_rows(chunk: NDArray) -> tuple[NDArray[np.intp], NDArray]:
    """First brightest row of each column and its value, (f, W) each. For 8-bit frames a packed
    key (value << 8 | 255 - row) reduced with max is 2.5 times faster than ``argmax`` along the
    rows (a strided axis); 16-bit frames pack into 32 bits."""
    R = chunk.shape[1]
    if chunk.dtype == np.uint8 and R <= 256:
        key_t, shift, top = np.uint16, 8, 255
    elif chunk.dtype in (np.uint8, np.uint16) and R <= 65536:
        key_t, shift, top = np.uint32, 16, 65535
    else:
        m = np.argmax(chunk, axis=1)
        return m, np.take_along_axis(chunk, m[:, None, :], axis=1)[:, 0]
    inv = (top - np.arange(R)).astype(key_t)[None, :, None]
    k = chunk.astype(key_t)
    k <<= shift
    k |= inv
    km = k.max(axis=1)
    return (top - (km & top)).astype(np.intp), km >> shift


def _saturated_offset(win: NDArray[np.float32], bg: NDArray[np.float32], sat: NDArray[np.bool_],
                      saturation: float) -> NDArray[np.float64]:
    """Centre of saturated stripes relative to their first saturated sample (the argmax): the
    vertex of a parabola fitted in log intensity to the two unclipped samples on each side of the
    plateau (exact for a Gaussian stripe), or the plateau's middle where the flanks are missing."""
    K = _HALF
    f, n, W = win.shape
    run = np.cumprod(win[:, K:] >= saturation, axis=1).sum(axis=1)  # plateau length from the argmax
    fi, ci = np.nonzero(sat)
    r = run[fi, ci]
    xs = np.stack([-2 * np.ones_like(r), -np.ones_like(r), r, r + 1], axis=1)  # offsets from the argmax
    rows = np.clip(K + xs, 0, n - 1)
    vals = win[fi[:, None], rows, ci[:, None]] - bg[fi, ci][:, None]
    ok = (np.all(vals > 0.5, axis=1) & np.all(win[fi[:, None], rows, ci[:, None]] < saturation, axis=1)
          & (K + r + 1 <= n - 1))
    y = np.log(np.maximum(vals, 0.5)).astype(np.float64)
    x = xs.astype(np.float64)
    # Least-squares parabola y = a x^2 + b x + c through the 4 points, batched normal equations.
    X = np.stack([x * x, x, np.ones_like(x)], axis=2)
    A = np.einsum("nki,nkj->nij", X, X)
    bvec = np.einsum("nki,nk->ni", X, y)
    det_ok = np.abs(np.linalg.det(A)) > 1e-9
    coef = np.zeros((x.shape[0], 3))
    good = ok & det_ok
    if good.any():
        coef[good] = np.linalg.solve(A[good], bvec[good][..., None])[..., 0]
    a, b = coef[:, 0], coef[:, 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        vertex = np.where(good & (a < 0), -b / (2 * a), np.nan)
    mid = (r - 1) / 2.0
    vertex = np.where(np.isfinite(vertex) & (vertex > -1) & (vertex < r), vertex, mid)
    out = np.zeros((f, W))
    out[fi, ci] = vertex
    return out


def _fast_chunk(chunk: NDArray, v0: int, min_snr: float, min_contrast: float, saturation: float
                ) -> tuple[NDArray[np.float64], NDArray[np.bool_], NDArray[np.float32], NDArray[np.float64]]:
    f, R, W = chunk.shape
    m, _ = _argmax_rows(chunk)  # (f, W): first brightest row
    offs = np.arange(-_HALF, _HALF + 1)
    idx = np.clip(m[:, None, :] + offs[None, :, None], 0, R - 1)
    win = np.take_along_axis(chunk, idx, axis=1).astype(np.float32)  # (f, 2K+1, W)
    K = _HALF
    lo = 0.5 * (win[:, 0] + win[:, 1])
    hi = 0.5 * (win[:, -1] + win[:, -2])
    bg = np.minimum(lo, hi)
    c = win[:, K]
    pk = c - bg
    noise = np.full(f, _noise(chunk))
    thr = np.maximum(min_snr * noise, min_contrast)[:, None]
    inside = (m >= 1) & (m <= R - 2)
    valid = (pk >= thr) & inside
    a = np.maximum(win[:, K - 1] - bg, 0.5)
    b = np.maximum(c - bg, 0.5)
    d = np.maximum(win[:, K + 1] - bg, 0.5)
    la, lb, ld = np.log(a), np.log(b), np.log(d)
    den = la - 2.0 * lb + ld
    with np.errstate(divide="ignore", invalid="ignore"):
        delta = np.where(den < 0, 0.5 * (la - ld) / den, 0.0)
    delta = np.clip(delta, -0.5, 0.5)
    sat = (c >= saturation) & valid
    if np.any(sat):
        delta = np.where(sat, _saturated_offset(win, bg, sat, saturation), delta)
    v = np.where(valid, m + delta + v0, np.nan)
    return v, valid, np.where(valid, pk, np.nan).astype(np.float32), noise


def extract_profiles(
    frames: ArrayLike,
    *,
    rows: tuple[int, int] | None = None,
    method: str = "fast",
    min_snr: float = 6.0,
    min_contrast_dn: float = 8.0,
    saturation: float | None = None,
) -> Profiles:
    """The stripe row of every column of every frame.

    Parameters
    ----------
    frames : array_like, shape (F, H, W) or (H, W)
        Mono frames, uint8 or uint16 (or float).
    rows : (int, int), optional
        Band of rows ``[v_lo, v_hi)`` where the stripe can be (:func:`row_band`); default all.
    method : str
        ``"fast"`` (see the module docstring) or ``"stripes"``
        (:func:`laserkit.laser.stripes.extract_stripe_batch`, ``auto``).
    min_snr : float
        A peak must stand ``min_snr`` noise sigmas above its local background ...
    min_contrast_dn : float
        ... and at least this many DN.
    saturation : float, optional
        Value at which a pixel is clipped (default: the dtype's maximum; none for floats).

    Returns
    -------
    Profiles
        Rows are full-frame rows (the band's offset is added back).

    Raises
    ------
    InputError
        Bad shape, dtype, band or method.
    """
    a = np.asarray(frames)
    if a.ndim == 2:
        a = a[None]
    if a.ndim != 3 or a.shape[0] == 0:
        raise InputError(f"frames: expected shape (F, H, W) of mono frames, got {np.shape(frames)}")
    if method not in PROFILE_METHODS:
        raise InputError(f"profile method: expected one of {list(PROFILE_METHODS)}, got {method!r}")
    F, H, W = a.shape
    v0, v1 = (0, H) if rows is None else (int(rows[0]), int(rows[1]))
    if not 0 <= v0 < v1 <= H or v1 - v0 < 2 * _HALF + 3:
        raise InputError(f"rows: expected a band 0 <= v_lo < v_hi <= {H} of at least {2 * _HALF + 3} rows, "
                         f"got {rows}")
    if saturation is None:
        saturation = float(np.iinfo(a.dtype).max) if np.issubdtype(a.dtype, np.integer) else np.inf
    band = a[:, v0:v1]
    if method == "stripes":
        from laserkit.laser.stripes import StripeParams, extract_stripe_batch

        res = extract_stripe_batch(band, params=StripeParams(min_snr=min_snr, min_contrast=min_contrast_dn))
        v = res.position_px + v0
        return Profiles(np.where(res.valid, v, np.nan), res.valid.copy(), res.peak.astype(np.float32),
                        np.broadcast_to(res.noise, (F,)).astype(np.float64))
    step = max(1, _CHUNK_PIXELS // ((v1 - v0) * W))
    out_v = np.empty((F, W))
    out_ok = np.empty((F, W), bool)
    out_pk = np.empty((F, W), np.float32)
    out_n = np.empty(F)
    for i in range(0, F, step):
        v, ok, pk, n = _fast_chunk(band[i: i + step], v0, min_snr, min_contrast_dn, saturation)
        out_v[i: i + step], out_ok[i: i + step], out_pk[i: i + step], out_n[i: i + step] = v, ok, pk, n
    return Profiles(out_v, out_ok, out_pk, out_n)


# ---------------------------------------------------------------------------------- triangulation
class SheetLUT:
    """Belt-frame points of the sheet for every pixel of a band of rows, interpolated in v.

    Parameters
    ----------
    camera : CameraModel
    sheet : Plane
        The laser sheet, camera frame.
    camera_from_belt : Pose
        ``cam_from_belt`` at the first frame (dst ``cam``).
    rows : (int, int), optional
        Band ``[v_lo, v_hi)``; default the whole image.

    Raises
    ------
    InputError
        The sheet does not cross the camera's view in the band (no pixel's ray meets it in front
        of the camera).
    """

    def __init__(self, camera: CameraModel, sheet: Plane, camera_from_belt: Pose,
                 rows: tuple[int, int] | None = None, *, source: str = "sheet") -> None:
        v0, v1 = (0, camera.height) if rows is None else (int(rows[0]), int(rows[1]))
        if not 0 <= v0 < v1 <= camera.height:
            raise InputError(f"rows: expected 0 <= v_lo < v_hi <= {camera.height}, got {rows}")
        self.camera, self.sheet, self.camera_from_belt = camera, sheet, camera_from_belt
        self.rows = (v0, v1)
        W = camera.width
        # One row more than the band: interpolation at v up to v_hi - 1 + 1.
        r = np.arange(v0, min(v1 + 1, camera.height))
        uu, vv = np.meshgrid(np.arange(W, dtype=np.float64), r.astype(np.float64))
        rays = camera.unproject(np.column_stack([uu.ravel(), vv.ravel()]))
        p_cam, _, ok = intersect_rays_plane(np.zeros(3), rays, sheet)
        if not ok.any():
            raise InputError(f"{source}: the laser plane (normal {np.round(sheet.normal, 4).tolist()}, "
                             f"distance_mm {sheet.distance_mm:.4g}) does not cross the camera's view in rows "
                             f"{v0}-{v1}: no pixel's ray meets it in front of the camera")
        belt_from_cam = camera_from_belt.inverse()
        p = np.full(p_cam.shape, np.nan)
        p[ok] = belt_from_cam.apply(p_cam[ok])
        if r[-1] == v1 - 1:  # band reaches the last image row: repeat it for the interpolation
            p = np.concatenate([p, p[-W:]])
        self.lut = p.reshape(-1, W, 3)
        self.lut.setflags(write=False)

    def points(self, v_px: NDArray[np.float64], valid: NDArray[np.bool_] | None = None
               ) -> NDArray[np.float64]:
        """Belt-frame points (frame 0, before the belt's travel is removed) of stripe rows.

        Parameters
        ----------
        v_px : ndarray, shape (F, W)
            Full-frame stripe rows, px (NaN where none).
        valid : ndarray of bool, shape (F, W), optional

        Returns
        -------
        ndarray, shape (F, W, 3)
            mm, belt frame; NaN where not valid or outside the band.
        """
        v = np.asarray(v_px, np.float64)
        if v.ndim != 2 or v.shape[1] != self.camera.width:
            raise InputError(f"v_px: expected shape (F, {self.camera.width}), got {v.shape}")
        ok = np.isfinite(v) if valid is None else (valid & np.isfinite(v))
        rel = np.where(ok, v - self.rows[0], 0.0)
        ok &= (rel >= 0) & (rel <= self.rows[1] - self.rows[0] - 1)
        rel = np.where(ok, rel, 0.0)
        i = np.floor(rel).astype(np.intp)
        f = (rel - i)[..., None]
        u = np.broadcast_to(np.arange(v.shape[1]), v.shape)
        out = self.lut[i, u] * (1.0 - f) + self.lut[i + 1, u] * f
        out[~ok] = np.nan
        return out

    def x_range_mm(self, z_mm: float) -> tuple[float, float]:
        """Belt x of the first and last image columns' sheet points at belt height ``z_mm`` (the
        field of view across the belt at that height), mm; NaN where that height is outside the
        band."""
        out = []
        for u in (0, self.camera.width - 1):
            col = self.lut[:, u, 2]
            s = np.flatnonzero(np.isfinite(col[:-1]) & np.isfinite(col[1:])
                               & (np.sign(col[:-1] - z_mm) != np.sign(col[1:] - z_mm)))
            if s.size == 0:
                out.append(np.nan)
                continue
            k = s[0]
            t = (z_mm - col[k]) / (col[k + 1] - col[k])
            out.append(float(self.lut[k, u, 0] * (1 - t) + self.lut[k + 1, u, 0] * t))
        return min(out), max(out)

    def column_spacing_mm(self, z_mm: float = 0.0) -> NDArray[np.float64]:
        """Distance between the points of neighbouring columns on the sheet at belt height
        ``z_mm`` (the sampling across the belt), shape (W - 1,), mm; NaN where the sheet's line
        at that height is outside the band."""
        z = self.lut[..., 2]
        W = z.shape[1]
        pts = np.full((W, 3), np.nan)
        for u in range(W):
            col = z[:, u]
            good = np.isfinite(col)
            if good.sum() < 2:
                continue
            s = np.flatnonzero(good[:-1] & good[1:] & (np.sign(col[:-1] - z_mm) != np.sign(col[1:] - z_mm)))
            if s.size == 0:
                continue
            k = s[0]
            t = (z_mm - col[k]) / (col[k + 1] - col[k])
            pts[u] = self.lut[k, u] * (1 - t) + self.lut[k + 1, u] * t
        return np.linalg.norm(np.diff(pts, axis=0), axis=1)


def row_band(camera: CameraModel, sheet: Plane, camera_from_belt: Pose, z_range_mm: tuple[float, float],
             *, margin_px: int = 6, source: str = "sheet") -> tuple[int, int]:
    """The rows ``[v_lo, v_hi)`` where the sheet's points with belt height in ``z_range_mm`` appear
    (over all columns), widened by ``margin_px`` for the stripe's width.

    Raises
    ------
    InputError
        No point of the sheet in that height range is in view (the sheet does not cross the belt
        in the image).
    """
    lo, hi = float(z_range_mm[0]), float(z_range_mm[1])
    if not hi > lo:
        raise InputError(f"z_range_mm: expected (low, high) with high > low, got {z_range_mm}")
    # Every 4th column is enough to find the band.
    cols = np.arange(0, camera.width, 4, dtype=np.float64)
    uu, vv = np.meshgrid(cols, np.arange(camera.height, dtype=np.float64))
    rays = camera.unproject(np.column_stack([uu.ravel(), vv.ravel()]))
    p_cam, _, ok = intersect_rays_plane(np.zeros(3), rays, sheet)
    if not ok.any():
        raise InputError(f"{source}: the laser plane does not cross the camera's view (no pixel's ray meets it "
                         "in front of the camera)")
    z = np.full(ok.shape, np.nan)
    z[ok] = camera_from_belt.inverse().apply(p_cam[ok])[:, 2]
    inside = (z >= lo) & (z <= hi)
    rows = np.flatnonzero(inside.reshape(vv.shape).any(axis=1))
    if rows.size == 0:
        raise InputError(f"{source}: no point of the laser plane with belt height in [{lo:g}, {hi:g}] mm is in "
                         "the image: the sheet does not cross the belt in the camera's view (check the sheet "
                         "and camera_from_belt)")
    return max(int(rows[0]) - margin_px, 0), min(int(rows[-1]) + 1 + margin_px, camera.height)


def relative_peak(z_mm: NDArray[np.float64], peak: NDArray, *, frames: int = 4, columns: int = 2,
                  dz_mm: float = 1.0) -> NDArray[np.float64]:
    """Each stripe point's peak relative to the mean peak of its neighbours on the same surface.

    Neighbours: the points up to ``frames`` frames before and after in the same column, and
    (separately) up to ``columns`` columns aside in the same frame, whose height differs by less
    than ``dz_mm``; the smaller of the two ratios is returned.
    A point where the laser sheet (across its thickness, between frames) or the pixel (between
    columns) only partly covers the surface has a lower peak than its neighbours: below 0.5 the
    sheet's or the pixel's centre is off that surface, and the point belongs to the other side of
    an edge.

    Parameters
    ----------
    z_mm : ndarray, shape (F, W)
        Height of each point (NaN where none), mm.
    peak : ndarray, shape (F, W)
        Stripe peak, DN (NaN where none).

    Returns
    -------
    ndarray, shape (F, W)
        Relative peak; 1 where a point has no neighbour on its surface, NaN where no point.
    """
    z = np.asarray(z_mm, np.float64)
    pk = np.asarray(peak, np.float64)
    if z.shape != pk.shape or z.ndim != 2:
        raise InputError(f"z_mm and peak: expected two arrays of one shape (F, W), got {z.shape}, {pk.shape}")
    F, W = z.shape
    zp = np.pad(z, ((frames, frames), (columns, columns)), constant_values=np.nan)
    pp = np.pad(np.nan_to_num(pk, nan=0.0), ((frames, frames), (columns, columns)))
    rel = np.ones(z.shape)
    # Along the frames and along the columns separately: at an edge across the frames the
    # neighbouring columns are as partial as the point itself, and the other way round.
    for offsets in ([(o, 0) for o in range(-frames, frames + 1) if o],
                    [(0, o) for o in range(-columns, columns + 1) if o]):
        acc = np.zeros(z.shape)
        n = np.zeros(z.shape)
        for dr, dc in offsets:
            zs = zp[frames + dr: frames + dr + F, columns + dc: columns + dc + W]
            with np.errstate(invalid="ignore"):
                same = np.abs(zs - z) < dz_mm
            acc += np.where(same, pp[frames + dr: frames + dr + F, columns + dc: columns + dc + W], 0.0)
            n += same
        with np.errstate(invalid="ignore", divide="ignore"):
            rel = np.minimum(rel, np.where(n > 0, pk / (acc / np.maximum(n, 1)), 1.0))
    return np.where(np.isfinite(z), rel, np.nan)
