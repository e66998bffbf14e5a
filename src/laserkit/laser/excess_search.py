"""Candidate search of the ``excess`` spot detector: the 3x3-smoothed colour-excess map
against a brightness-dependent noise threshold, one candidate per component of the threshold
mask 4x max-pooled.

On large uint8 frames a 2x-binned copy, scanned in strips that stay in cache, flags the 4x4
cells where a spot could pass (at a lower cut, so that no spot the full-resolution rule accepts
is lost) and the full-resolution rule decides in those cells only; the components, their
blocks and the candidates' order are those of the whole-frame search, which still serves
small, non-uint8 and crowded frames.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import numpy as np
from numpy.typing import NDArray

from laserkit.laser.colour import _channels, _LazyExcess
from laserkit.laser.spot_noise import _NoiseModel

if TYPE_CHECKING:
    from laserkit.laser.spots import SpotParams


def _detection_map(channels: list[NDArray], color: str) -> NDArray[np.int16]:
    """Colour excess smoothed by a 3x3 box (a matched filter for spots of 1-2 px radius: about
    1.5x the SNR of single pixels), computed with OpenCV's SIMD kernels (fast on 5 Mpx)."""
    import cv2

    # Unnormalised 3x3 sums (at most 9 * 255 in magnitude) stay in int16: no float pass.
    return cv2.boxFilter(_excess16_of(channels, color), cv2.CV_16S, (3, 3), normalize=False)


def _excess16_of(channels: list[NDArray] | tuple[NDArray, ...], color: str) -> NDArray[np.int16]:
    """The colour excess ``C - (O1 + O2) / 2`` of uint8 channels, the half rounded to the
    nearest even integer by OpenCV, int16."""
    import cv2

    c, o1, o2 = _channels(color)
    return cv2.subtract(channels[c], cv2.addWeighted(channels[o1], 0.5, channels[o2], 0.5, 0.0), dtype=cv2.CV_16S)


def _candidates(dmap: NDArray, above: NDArray[np.bool_], pool: int) -> list[tuple[int, int]]:
    """Local maxima of ``dmap`` where ``above`` (the pixels over the threshold, shaped like
    ``dmap``), as full-resolution (v, u).

    The threshold mask is any-pooled by ``pool`` (an area resize of the mask, which keeps a
    single hot pixel) so that connected components run on a small image; each component's
    maximum is then found at full resolution.
    """
    import cv2

    H, W = dmap.shape
    # 255, not 1: an area resize rounds the mean of the pooled cell, and one hot pixel in 16
    # must survive (255 / 16 > 0.5).
    mask = above.astype(np.uint8) * np.uint8(255)
    if pool > 1:
        small = cv2.resize(mask, (W // pool, H // pool), interpolation=cv2.INTER_AREA)
        small = (small > 0).astype(np.uint8)
    else:
        small = mask
    n, labels, stats, _ = cv2.connectedComponentsWithStats(small, connectivity=8)
    out = []
    for k in range(1, n):
        x, y, w, h, _ = stats[k]
        y0, y1 = y * pool, min((y + h) * pool + pool, H)
        x0, x1 = x * pool, min((x + w) * pool + pool, W)
        block = np.where(mask[y0:y1, x0:x1] > 0, dmap[y0:y1, x0:x1], np.iinfo(np.int32).min if
                         np.issubdtype(dmap.dtype, np.integer) else -np.inf)
        j, i = np.unravel_index(int(np.argmax(block)), block.shape)
        out.append((y0 + j, x0 + i))
    return out


class _Rule(NamedTuple):
    """The full-resolution detection rule of one colour: the 3x3 box sums of the colour excess
    against ``t0`` (the noise at the darkest level, or the minimum peak), or, in a bright scene
    (``bright``), each pixel against the noise at its own brightness (3x3 mean of the channels'
    mean), or the minimum peak ``floor_dn``."""

    t0: float
    k3: float
    floor_dn: float
    nm: _NoiseModel
    bright: bool = False

    def threshold(self, brightness: NDArray[np.float32]) -> NDArray[np.float32]:
        """The bright-scene branch's per-pixel threshold (float32, as the detector computes it)."""
        nm = self.nm
        return np.maximum(self.k3 * np.sqrt(np.maximum(nm.a + nm.b * brightness, 0.09)), self.floor_dn)


def _brightness(img: NDArray) -> NDArray:
    """3x3 mean of the rounded mean of the channels (the bright-scene branch's brightness)."""
    import cv2

    grey = cv2.transform(np.ascontiguousarray(img), np.full((1, 3), 1.0 / 3.0)).astype(np.float32)
    return cv2.blur(grey, (3, 3))


def _fullres_peaks(img: NDArray, channels: list[NDArray] | None, excess: NDArray | _LazyExcess, color: str,
                   rule: _Rule, pool: int) -> list[tuple[int, int, float]]:
    """Candidate peaks ``(v, u, dmap[v, u])`` of one colour from the detection map of the whole
    frame (``channels``: the uint8 image split, or None for other dtypes)."""
    import cv2

    H, W = img.shape[:2]
    if channels is not None:
        dmap = _detection_map(channels, color)
    else:
        dmap = cv2.boxFilter(np.asarray(excess, np.float32), cv2.CV_32F, (3, 3), normalize=False)
    # Noise of 3x3 sums of the map: three times the pixel noise (independent pixels).
    # The first cut uses the quietest (darkest) level; where that lets through many
    # pixels (a bright scene, whose photon noise is several times the dark level's),
    # every pixel is held against the noise at its own brightness before labelling;
    # each candidate is then checked at its own brightness.
    above = dmap > rule.t0
    if rule.nm.b > 0 and np.count_nonzero(above) > 1e-3 * H * W:
        above = dmap > rule.threshold(_brightness(img))
    return [(v, u, float(dmap[v, u])) for v, u in _candidates(dmap, above, pool)]


def _excess16(img: NDArray[np.uint8], color: str) -> NDArray:
    """The colour excess of a uint8 RGB image (or block) as :func:`_detection_map` computes it."""
    import cv2

    return _excess16_of(cv2.split(np.ascontiguousarray(img)), color)


def _block_above(img: NDArray[np.uint8], color: str, rule: _Rule, y0: int, y1: int, x0: int, x1: int
                 ) -> tuple[NDArray, NDArray[np.bool_]]:
    """The whole frame's detection map and threshold mask, rows y0:y1 and columns x0:x1,
    computed on that block and a one-pixel frame around it only: inside the image the frame
    supplies the 3x3 filters' neighbours, at the image's edges the block's edge is the image's
    and the filters' reflected border is the same (sums of integers: exact)."""
    import cv2

    H, W = img.shape[:2]
    r0, r1, c0, c1 = max(y0 - 1, 0), min(y1 + 1, H), max(x0 - 1, 0), min(x1 + 1, W)
    blk = img[r0:r1, c0:c1]
    crop = (slice(y0 - r0, y1 - r0), slice(x0 - c0, x1 - c0))
    d = cv2.boxFilter(_excess16(blk, color), cv2.CV_16S, (3, 3), normalize=False)[crop]
    return d, d > (rule.threshold(_brightness(blk)[crop]) if rule.bright else rule.t0)


def _cells_above(img: NDArray[np.uint8], color: str, cells: NDArray[np.intp], rule: _Rule) -> NDArray[np.intp]:
    """Number of pixels above the full-resolution rule in each of many scattered 4x4 cells
    (flat indices into the (H/4, W/4) cell grid), for all at once.

    Each cell's pixels and a one-pixel frame (reflected at the image's edges like the 3x3
    filters' border) are gathered into one (n, 6, 6) stack, six 18-byte row pieces per cell;
    then one OpenCV pass makes the excess (and the brightness) and numpy sums of shifted views
    the 3x3 box. (A per-cell OpenCV call costs tens of microseconds of overhead, and thousands
    of cells can be flagged; this costs about half a microsecond per cell.)"""
    H, W = img.shape[:2]
    cy, cx = np.divmod(cells, W // 4)
    n = cells.size
    rows = np.abs(4 * cy[:, None] + np.arange(-1, 5))
    rows = np.where(rows > H - 1, 2 * (H - 1) - rows, rows)
    start = np.minimum(np.maximum(12 * cx - 3, 0), 3 * W - 18)
    # Every 18-byte piece of every row, as a strided view of the image (no copy).
    if img.flags.c_contiguous:
        pieces = np.ndarray((H, 3 * W - 17, 18), np.uint8, buffer=img, strides=(3 * W, 1, 1))
    else:
        pieces = np.lib.stride_tricks.sliding_window_view(img.reshape(H, 3 * W), 18, axis=1)
    win = pieces[rows, start[:, None]].reshape(n, 6, 6, 3)
    # Cells on the left and right edges: the clipped pieces start one pixel late or early;
    # reorder them into the reflected frame.
    left, right = cx == 0, cx == W // 4 - 1
    if left.any():
        win[left] = win[left][:, :, [1, 0, 1, 2, 3, 4]]
    if right.any():
        win[right] = win[right][:, :, [1, 2, 3, 4, 5, 4]]
    stack = win.reshape(n * 6, 6, 3)
    e = _excess16(stack, color).reshape(n, 6, 6)
    r3 = e[:, :, :-2] + e[:, :, 1:-1] + e[:, :, 2:]
    d3 = r3[:, :-2] + r3[:, 1:-1] + r3[:, 2:]
    # The brightness's 3x3 mean over each window (rows of neighbouring windows mix only into
    # the frame, which is dropped).
    thr = rule.threshold(_brightness(stack).reshape(n, 6, 6)[:, 1:5, 1:5]) if rule.bright else rule.t0
    return np.count_nonzero((d3 > thr).reshape(n, 16), axis=1)


#: Pre-screen threshold on the binned map, as a fraction of the full-resolution threshold.
#: A spot's light in the best 3x3 window (the full-resolution statistic) against the best
#: 4x4 window at stride 2 (the binned statistic, which holds 16 pixels' noise instead of 9):
#: for a Gaussian spot of 1 px RMS radius, 0.75 of its flux at best in the 3x3, 0.70 at worst
#: in the 4x4 (the spot one pixel from the window's centre in both axes). In units of their
#: own noise (3 sigma for the 3x3 sum, 4 sigma for the 4x4) a spot at the full-resolution
#: threshold of k sigma therefore has at least 0.70 / 0.75 * 3 / 4 * k = 0.70 k in the binned
#: map; point-like spots (all light in one pixel) 0.75 k, larger ones more. The binning's
#: rounding and the two statistics' different noise samples spread that, so the cut is set
#: at 0.6 k. In simulation (one spot, flux swept from 0.8 to 1.6 times the threshold) the
#: pre-screen then loses 0.7 % of the barely detectable spots of 0.5 px RMS radius, 0.1 % at
#: 1 px and none from 1.5 px; such spots are refused as too faint afterwards anyway (a peak
#: of 2-3 noise sigmas; spots that pass have twice the threshold's light). It costs about
#: 1 000 flagged cells per colour on a 5 Mpx frame (cheap: they are checked at full
#: resolution in a vectorised pass); 0.55 k would cost 1 ms more, 0.5 k 3 ms. Noise maxima
#: within 10 % of the threshold, which end as "too faint" rejections, have nothing outside
#: their 3x3 window to lift the 4x4 one: the pre-screen misses some of them (1-25 % in
#: simulation, as the threshold sits higher or lower in the noise).
_PRESCREEN_FRACTION = 0.6


def _prescreen_cut(rule: _Rule) -> float | NDArray[np.int16]:
    """The pre-screen's threshold on 2x the binned map's 2x2 sums (an integer map): 2x the 4x4
    sum / 4, whose noise matches the 3x3 sum's / 3, against the fraction _PRESCREEN_FRACTION
    of the rule's threshold / 3. In a bright scene a table by the binned brightness (taken 1 DN
    lower: the binned image is rounded), else a number."""
    if not rule.bright:
        return float(np.floor(2.0 * _PRESCREEN_FRACTION * rule.t0 / 3.0))
    level = np.maximum(np.arange(256, dtype=np.float32) - 1.0, 0.0)
    return np.floor(2.0 * _PRESCREEN_FRACTION * rule.threshold(level) / 3.0).astype(np.int16)


def _nonzero(mask: NDArray[np.uint8]) -> NDArray[np.intp]:
    """Flat indices of the nonzero pixels of a sparse uint8 image, in raster order
    (cv2.findNonZero: 10x faster than np.flatnonzero on uint8)."""
    import cv2

    pts = cv2.findNonZero(mask)
    if pts is None:
        return np.empty(0, np.intp)
    xy = pts.reshape(-1, 2).astype(np.intp)
    return xy[:, 1] * mask.shape[1] + xy[:, 0]


class _Prescreen:
    """The pre-screen of a large uint8 frame on its 2x-binned copy, for each colour: the 4x4
    cells where some 4x4 window at stride 2 of the colour excess exceeds the colour's cut
    (:func:`_prescreen_cut`; in a bright scene, the cut at a lower bound of the brightness in
    the window), and the scratch images of the cell search.

    The frame is binned and screened in strips of 256 rows, whose maps stay in the cache (on
    the whole frame, each of the dozen passes streams megabytes from memory: 30 % slower);
    all buffers are views of one allocation (numpy asks the kernel for huge pages from 4 MB:
    a dozen fresh arrays of 1-2 MB each cost more in page faults than the passes that fill
    them).
    """

    ROWS = 128  # binned rows per strip

    def __init__(self, img: NDArray[np.uint8], cuts: dict[str, float | NDArray[np.int16]]) -> None:
        import cv2

        H, W = img.shape[:2]
        h, w, hc, wc = H // 2, W // 2, H // 4, W // 4
        n, m, nc = (self.ROWS + 1) * w, self.ROWS * w, hc * wc
        sizes = {"binned": 3 * n, "ch": 3 * n, "e2": 2 * n, "s2": 2 * n, "cut": 2 * m, "flag": n, "grow": m,
                 "grey": 2 * n, "labels": 4 * nc, "cells": nc, "done": nc, "todo": nc,
                 **{f"pooled_{c}": nc for c in cuts}}
        buf = np.empty(max(sum(sizes.values()), 1 << 22), np.uint8)
        view: dict[str, NDArray] = {}
        at = 0
        for k, nb in sizes.items():
            view[k] = buf[at:at + nb]
            at += nb
        self.labels = view["labels"].view(np.int32).reshape(hc, wc)
        self.cells = view["cells"].reshape(hc, wc)
        self.done = view["done"].reshape(hc, wc)
        self.todo = view["todo"].reshape(hc, wc)
        self.flagged = {c: view[f"pooled_{c}"].reshape(hc, wc) for c in cuts}
        binned = view["binned"].reshape(self.ROWS + 1, w, 3)
        ch = [view["ch"][k * n:(k + 1) * n].reshape(self.ROWS + 1, w) for k in range(3)]
        e2 = view["e2"].view(np.int16).reshape(self.ROWS + 1, w)
        s2 = view["s2"].view(np.int16).reshape(self.ROWS + 1, w)
        cutmap = view["cut"].view(np.int16).reshape(self.ROWS, w)
        # Row 0 of flag: the last flagged row of the strip above (0 above the first strip).
        flag = view["flag"].reshape(self.ROWS + 1, w)
        grow = view["grow"].reshape(self.ROWS, w)
        grey = view["grey"][:n].reshape(self.ROWS + 1, w)
        grey_lo = view["grey"][n:].reshape(self.ROWS + 1, w)
        bright = any(not isinstance(cut, float) for cut in cuts.values())
        last = {c: np.zeros(w, np.uint8) for c in cuts}
        for y0 in range(0, h, self.ROWS):
            y1 = min(y0 + self.ROWS, h)
            r = y1 - y0
            # One binned row more for the windows of the strip's last row, but at the bottom.
            rb = r + (y1 < h)
            cv2.resize(img[2 * y0:2 * (y0 + rb)], (w, rb), dst=binned[:rb], interpolation=cv2.INTER_AREA)
            chs = [x[:rb] for x in ch]
            cv2.split(binned[:rb], chs)
            if bright:
                # A lower bound of the brightness (the channels' mean) of the 3x3 windows in
                # each 4x4 one: the darkest channel of its darkest binned pixel (cv2.min is 6x
                # faster than a weighted mean, and a laser's light raises only its channel).
                cv2.min(chs[0], chs[1], dst=grey[:rb])
                cv2.min(grey[:rb], chs[2], dst=grey[:rb])
                cv2.erode(grey[:rb], np.ones((2, 2), np.uint8), dst=grey_lo[:rb], anchor=(0, 0))
            for color, cut in cuts.items():
                c, o1, o2 = _channels(color)
                e, s_ = e2[:rb], s2[:rb]
                # Twice the binned excess, 2C - O1 - O2, in int16: no second rounding of
                # (O1 + O2) / 2.
                cv2.add(chs[c], chs[c], dst=e, dtype=cv2.CV_16S)
                cv2.add(chs[o1], chs[o2], dst=s_, dtype=cv2.CV_16S)
                cv2.subtract(e, s_, dst=e)
                # 2x2 sums of the binned map = 4x4 sums of the full-resolution one / 4, at
                # stride 2 (the window at (y, x) covers full-resolution rows 2y..2y+3 and
                # columns 2x..2x+3), as two adds of shifted views (cv2.boxFilter on int16 is
                # 7x slower). The frame's last row and column, whose windows would leave it,
                # stay 0: the windows before them cover their pixels.
                cv2.add(e[:-1], e[1:], dst=s_[:rb - 1])
                s4 = e[:r]
                cv2.add(s_[:r, :-1], s_[:r, 1:], dst=s4[:, :-1])
                s4[:, w - 1] = 0
                if rb == r:
                    s4[r - 1] = 0
                flag[0] = last[color]
                if isinstance(cut, float):
                    cv2.compare(s4, cut, cv2.CMP_GT, dst=flag[1:r + 1])  # type: ignore[call-overload]
                else:
                    cv2.LUT(grey_lo[:r], cut, dst=cutmap[:r])
                    cv2.compare(s4, cutmap[:r], cv2.CMP_GT, dst=flag[1:r + 1])
                last[color][:] = flag[r]
                # A window starting on an odd binned row or column reaches into the next
                # 4x4 cell: dilate the flags one row down and one column right (cv2.max of
                # shifted views: 3x faster than cv2.dilate), then any-pool 2x2 into cells.
                g = grow[:r]
                cv2.max(flag[1:r + 1], flag[:r], dst=g)
                f2 = flag[1:r + 1]
                cv2.max(g[:, 1:], g[:, :-1], dst=f2[:, 1:])
                f2[:, 0] = g[:, 0]
                cv2.resize(f2, (wc, r // 2), dst=self.flagged[color][y0 // 2:y1 // 2],
                           interpolation=cv2.INTER_AREA)  # any of 2x2: > 0


def _dark_count_estimate(img: NDArray[np.uint8], color: str, rule: _Rule, samples: int = 1024) -> float:
    """Estimated number of pixels over the darkest-level threshold in the whole frame, from an
    even lattice of about ``samples`` 4x4 cells checked at full resolution."""
    n_cells = (img.shape[0] // 4) * (img.shape[1] // 4)
    step = max(n_cells // samples, 1)
    lattice = np.arange(step // 2, n_cells, step, dtype=np.intp)
    return float(_cells_above(img, color, lattice, rule._replace(bright=False)).sum()) * step


def _binned_peaks(img: NDArray[np.uint8], ps: _Prescreen, color: str, rule: _Rule, check_count: bool
                  ) -> list[tuple[int, int, float]] | None:
    """The candidate peaks of :func:`_fullres_peaks` (pool 4) without the full-resolution map:
    from the cells the binned pre-screen flags (:class:`_Prescreen`), the full-resolution
    ``rule`` in those cells and the cells around them.

    The full-resolution cells above threshold reached from the flagged ones (grown until no
    neighbour is above) are labelled as the whole-frame path labels its pooled mask, and
    each component's maximum is found in the same block, so the candidates, and their order,
    are the same; only a component the pre-screen does not touch at all is missed.
    Returns None where the whole-frame path is cheaper (very many flagged cells) or, with
    ``check_count``, must decide (the darkest-level threshold lets through enough pixels that
    the whole frame may be in the bright-scene branch).
    """
    import cv2

    H, W = img.shape[:2]
    cw = W // 4
    todo = _nonzero(ps.flagged[color])
    max_cells = ps.cells.size // 20
    if todo.size > max_cells:
        return None  # a busy frame: the whole-frame maps are cheaper than checking this many cells
    cells, done = ps.cells, ps.done  # full-resolution cells above threshold, cells already checked: 255
    cells.fill(0)
    done.fill(0)
    n_done, n_above = 0, 0
    kernel = np.ones((3, 3), np.uint8)
    while todo.size:
        n_done += todo.size
        if n_done > max_cells:
            return None
        count = _cells_above(img, color, todo, rule)
        done.reshape(-1)[todo] = 255
        hit = todo[count > 0]
        if not hit.size:
            break
        cells.reshape(-1)[hit] = 255
        n_above += int(count.sum())
        # A component can continue into cells the pre-screen did not flag: follow it.
        cv2.dilate(cells, kernel, dst=ps.todo)
        cv2.subtract(ps.todo, done, dst=ps.todo)
        todo = _nonzero(ps.todo)
    # The whole-frame path holds every pixel against its own brightness's noise when over
    # 1e-3 of the pixels pass the darkest-level threshold; near that count (the pre-screen
    # may not reach every one) leave the decision to it.
    if check_count and n_above > 0.5e-3 * H * W:
        return None
    n, labels = cv2.connectedComponents(cells, ps.labels, connectivity=8)
    if n <= 1:
        return []
    # Bounding boxes from the few labelled cells (connectedComponentsWithStats scans every
    # cell for them: 2 ms on 5 Mpx); the labels are the same, so the order is too.
    on = _nonzero(cells)
    lab = labels.reshape(-1)[on].astype(np.intp)
    ys, xs = np.divmod(on, cw)
    y_lo = np.full(n, H, np.intp)
    y_hi = np.zeros(n, np.intp)
    x_lo = np.full(n, W, np.intp)
    x_hi = np.zeros(n, np.intp)
    np.minimum.at(y_lo, lab, ys)
    np.maximum.at(y_hi, lab, ys)
    np.minimum.at(x_lo, lab, xs)
    np.maximum.at(x_hi, lab, xs)
    out = []
    for k in range(1, n):
        # The block and the masked maximum of _candidates (pool 4), on this block only.
        y0, y1 = int(y_lo[k]) * 4, min(int(y_hi[k]) * 4 + 8, H)
        x0, x1 = int(x_lo[k]) * 4, min(int(x_hi[k]) * 4 + 8, W)
        d, above = _block_above(img, color, rule, y0, y1, x0, x1)
        block = np.where(above, d, np.iinfo(np.int32).min)
        j, i = np.unravel_index(int(np.argmax(block)), block.shape)
        out.append((y0 + int(j), x0 + int(i), float(d[j, i])))
    return out


#: Frames of more pixels than this (uint8, sides multiples of 4) are pre-screened on a
#: 2x-binned copy (:class:`_Prescreen`); smaller ones, and others, use the full-resolution map.
_BINNED_MIN_PX = 1_000_000


def _excess_candidates(img: NDArray, colors: tuple[str, ...], excess: dict, noise_model: dict[str, _NoiseModel],
                       p: SpotParams) -> list[tuple[str, int, int]]:
    """Candidates ``(colour, v, u)`` of the ``excess`` detector, in the order they are measured.

    Per colour: the local maxima of the 3x3-box colour-excess map above the threshold at the
    darkest level (per pixel, at its own brightness, in a bright scene), one per component of
    the threshold mask any-pooled 4x (large frames) or not pooled, each kept if it also passes
    the threshold at its local brightness. Large uint8 frames are pre-screened on a 2x-binned
    copy (one full-frame pass instead of a full-resolution map per colour) and the
    full-resolution rule decides in the flagged cells only (:func:`_binned_peaks`).
    """
    import cv2

    H, W = img.shape[:2]
    fast = img.dtype == np.uint8
    pool = 4 if H * W > 1_000_000 else 1
    k3 = p.threshold_sigma * 3.0
    rules = {c: _Rule(max(k3 * float(noise_model[c].sigma(0.0)), 3.0 * p.min_peak_dn), k3, 3.0 * p.min_peak_dn,
                      noise_model[c]) for c in colors}
    binned = fast and pool == 4 and H * W > _BINNED_MIN_PX and H % 4 == 0 and W % 4 == 0 and min(H, W) >= 16
    screened: dict[str, _Rule] = {}
    if binned:
        img = np.ascontiguousarray(img)  # (cells are gathered through a strided view of it)
        limit = 1e-3 * H * W
        for c, rule in rules.items():
            if rule.nm.b <= 0:
                screened[c] = rule
                continue
            # Which branch the whole-frame path takes depends on how many pixels of the
            # whole frame pass the darkest-level threshold: estimated from a sample, decided
            # here where it is far from the limit (the whole-frame path decides otherwise).
            est = _dark_count_estimate(img, c, rule)
            if est > 4.0 * limit:
                screened[c] = rule._replace(bright=True)
            elif est < 0.25 * limit:
                screened[c] = rule
    ps = _Prescreen(img, {c: _prescreen_cut(r) for c, r in screened.items()}) if screened else None
    channels: list[NDArray] | None = None
    out = []
    for c in colors:
        rule = rules[c]
        peaks = None
        if ps is not None and c in screened:
            r = screened[c]
            peaks = _binned_peaks(img, ps, c, r, check_count=rule.nm.b > 0 and not r.bright)
        if peaks is None:
            if fast and channels is None:
                channels = list(cv2.split(img))
            peaks = _fullres_peaks(img, channels, excess[c], c, rule, pool)
        for v, u, peak_d in peaks:
            win = img[max(v - 1, 0):v + 2, max(u - 1, 0):u + 2].astype(np.float32)
            b_loc = float(win.mean())
            if peak_d > k3 * float(rule.nm.sigma(b_loc)):
                out.append((c, v, u))
    return out
