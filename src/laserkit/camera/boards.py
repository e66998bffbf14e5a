"""Calibration targets and their detection in images: chessboards and ChArUco boards.

Board frame (OpenCV's object points): origin at the first inner corner, x along the board's
columns, y along its rows, z = x cross y (into the board, away from a camera that sees x
right and y down). Corner ``i`` of a chessboard with ``cols`` inner corners per row is at
``((i % cols) * square_x_mm, (i // cols) * square_y_mm, 0)``.

Detection of a chessboard (:func:`detect_board`):

1. ``cv2.findChessboardCornersSB`` (the sector-based detector, robust to blur and noise);
2. where it fails, ``cv2.findChessboardCorners`` (the classic quad detector: on the real
   data set of the project SB finds only 5 boards of 14, the classic detector all 14), and
   where that fails too, SB again with ``CALIB_CB_EXHAUSTIVE`` (6 of 14 on the real set, but
   0.6 s instead of 0.2 s per 1152x768 image);
3. in both cases the corners are then refined by ``cv2.cornerSubPix`` with a window scaled to
   the board's smallest corner spacing in the image. SB's own subpixel estimate (even with
   ``CALIB_CB_ACCURACY``) is 0.05-0.2 px off the true corners on rendered and real images,
   ``cornerSubPix`` brings it to 0.02 px on renders and onto the Bouguet toolbox's clicks
   (0.004 px) on the real images;
4. the corner order is made canonical: OpenCV may return a chessboard from either end, so the
   list is reversed when its first corner lies further right-and-down in the image than its
   last. Two cameras of a stereo rig then label the corners alike.

When no board of the requested size is found, a few neighbouring sizes are tried (e.g. the
count of squares given instead of inner corners) so that the reason can say
"found 10x7 inner corners, expected 11x7".

ChArUco boards are detected with ``cv2.aruco.CharucoDetector``; partial views are fine, each
corner carries its id.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from laserkit.errors import InputError

__all__ = [
    "board_pose",
    "Chessboard",
    "CharucoBoard",
    "Board",
    "Detection",
    "Rejection",
    "BoardNotFoundError",
    "parse_board_size",
    "parse_square_size",
    "detect_board",
    "detect_boards",
    "load_gray",
    "check_same_size",
]

#: cornerSubPix stops after this many iterations or when a corner moves less than EPS px.
SUBPIX_MAX_ITER = 100
SUBPIX_EPS_PX = 1e-5
#: Half-width of the cornerSubPix window as a fraction of the smallest corner spacing (px):
#: the window must not reach the neighbouring corners.
SUBPIX_WINDOW_FRACTION = 0.4
SUBPIX_WINDOW_MIN = 2
SUBPIX_WINDOW_MAX = 10
#: A ChArUco view needs at least this many corners to constrain a pose and the intrinsics.
CHARUCO_MIN_CORNERS = 6


# ---------------------------------------------------------------------------------- boards
def _positive(value: Any, what: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{what}: expected a number, got {value!r}") from None
    if not np.isfinite(v) or v <= 0:
        raise InputError(f"{what}: expected a positive finite number, got {value!r}")
    return v


def _count(value: Any, what: str, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise InputError(f"{what}: expected an integer >= {minimum}, got {value!r}")
    return int(value)


@dataclass(frozen=True)
class Chessboard:
    """A chessboard target.

    Parameters
    ----------
    cols, rows : int
        Inner corners per row and per column (``--board 9x6``: 9 columns, 6 rows); >= 2.
    square_mm : float
        Side of a square along the board's x axis (the rows of corners), mm.
    square_y_mm : float or None
        Side along the board's y axis, mm, for printed boards whose squares are not quite
        square (printers scale x and y differently); None means ``square_mm``.
    """

    cols: int
    rows: int
    square_mm: float
    square_y_mm: float | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "cols", _count(self.cols, "chessboard cols (inner corners)", 2))
        object.__setattr__(self, "rows", _count(self.rows, "chessboard rows (inner corners)", 2))
        object.__setattr__(self, "square_mm", _positive(self.square_mm, "chessboard square_mm"))
        if self.square_y_mm is not None:
            object.__setattr__(self, "square_y_mm", _positive(self.square_y_mm, "chessboard square_y_mm"))

    @property
    def pattern_size(self) -> tuple[int, int]:
        """(cols, rows) inner corners, as OpenCV's ``patternSize``."""
        return self.cols, self.rows

    @property
    def square_xy_mm(self) -> tuple[float, float]:
        """Square sides along x and y, mm."""
        return self.square_mm, self.square_mm if self.square_y_mm is None else self.square_y_mm

    @property
    def n_corners(self) -> int:
        return self.cols * self.rows

    def object_points(self) -> NDArray[np.float64]:
        """Inner corners in the board frame, shape (cols * rows, 3), mm, row by row."""
        sx, sy = self.square_xy_mm
        jj, ii = np.mgrid[0 : self.rows, 0 : self.cols]
        return np.column_stack([ii.ravel() * sx, jj.ravel() * sy, np.zeros(ii.size)])

    def describe(self) -> str:
        sx, sy = self.square_xy_mm
        sq = f"{sx:g} mm" if sx == sy else f"{sx:g} x {sy:g} mm"
        return f"chessboard {self.cols}x{self.rows} inner corners, {sq} squares"

    def to_dict(self) -> dict[str, Any]:
        sx, sy = self.square_xy_mm
        return {"type": "chessboard", "inner_corners": [self.cols, self.rows], "square_x_mm": sx, "square_y_mm": sy}


#: ArUco dictionaries by name, e.g. ``DICT_5X5_100``.
def _aruco_dictionary(name: str) -> Any:
    import cv2

    code = getattr(cv2.aruco, name, None) if name.startswith("DICT_") else None
    if not isinstance(code, int):
        known = sorted(n for n in dir(cv2.aruco) if n.startswith("DICT_"))
        raise InputError(f"unknown ArUco dictionary {name!r}; choose from {', '.join(known)}")
    return cv2.aruco.getPredefinedDictionary(code)


@dataclass(frozen=True)
class CharucoBoard:
    """A ChArUco board (a chessboard with ArUco markers in its white squares).

    Parameters
    ----------
    squares_x, squares_y : int
        Squares (not corners) along x and y, as OpenCV's ``CharucoBoard((squares_x, squares_y), ...)``;
        the inner corners are (squares_x - 1) x (squares_y - 1).
    square_mm, marker_mm : float
        Side of a square and of a marker, mm (marker < square).
    dictionary : str
        ArUco dictionary name (``DICT_4X4_50`` ... ``DICT_APRILTAG_36h11``).
    legacy : bool
        The pattern of OpenCV < 4.6 and of calib.io (differs for an even ``squares_y``).
        A mismatch is silent in OpenCV: markers are found but no ChArUco corners.
    """

    squares_x: int
    squares_y: int
    square_mm: float
    marker_mm: float
    dictionary: str = "DICT_5X5_100"
    legacy: bool = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "squares_x", _count(self.squares_x, "charuco squares_x", 3))
        object.__setattr__(self, "squares_y", _count(self.squares_y, "charuco squares_y", 3))
        object.__setattr__(self, "square_mm", _positive(self.square_mm, "charuco square_mm"))
        object.__setattr__(self, "marker_mm", _positive(self.marker_mm, "charuco marker_mm"))
        if self.marker_mm >= self.square_mm:
            raise InputError(f"charuco marker_mm ({self.marker_mm}) must be smaller than square_mm ({self.square_mm})")
        d = _aruco_dictionary(self.dictionary)
        n_markers = (self.squares_x * self.squares_y) // 2
        if d.bytesList.shape[0] < n_markers:
            raise InputError(f"charuco: dictionary {self.dictionary} has {d.bytesList.shape[0]} markers, "
                             f"a {self.squares_x}x{self.squares_y} board needs {n_markers}")

    @property
    def n_corners(self) -> int:
        return (self.squares_x - 1) * (self.squares_y - 1)

    def object_points(self) -> NDArray[np.float64]:
        """Inner (ChArUco) corners in the board frame, shape (n_corners, 3), mm, by id.

        Origin at corner id 0, the board's first inner corner, like a chessboard's.
        """
        s = self.square_mm
        nx, ny = self.squares_x - 1, self.squares_y - 1
        jj, ii = np.mgrid[0:ny, 0:nx]
        return np.column_stack([ii.ravel() * s, jj.ravel() * s, np.zeros(ii.size)])

    def cv_board(self) -> Any:
        """The ``cv2.aruco.CharucoBoard``."""
        import cv2

        b = cv2.aruco.CharucoBoard((self.squares_x, self.squares_y), self.square_mm, self.marker_mm,
                                   _aruco_dictionary(self.dictionary))
        b.setLegacyPattern(bool(self.legacy))
        return b

    def image(self, px_per_mm: float = 4.0, margin_mm: float = 10.0) -> NDArray[np.uint8]:
        """The board as a printable grey image, (H, W) uint8, at ``px_per_mm``."""
        w = int(round((self.squares_x * self.square_mm + 2 * margin_mm) * px_per_mm))
        h = int(round((self.squares_y * self.square_mm + 2 * margin_mm) * px_per_mm))
        return self.cv_board().generateImage((w, h), marginSize=int(round(margin_mm * px_per_mm)), borderBits=1)

    def describe(self) -> str:
        return (f"ChArUco {self.squares_x}x{self.squares_y} squares of {self.square_mm:g} mm, "
                f"markers {self.marker_mm:g} mm {self.dictionary}{' (legacy)' if self.legacy else ''}")

    def to_dict(self) -> dict[str, Any]:
        return {"type": "charuco", "squares": [self.squares_x, self.squares_y], "square_mm": self.square_mm,
                "marker_mm": self.marker_mm, "dictionary": self.dictionary, "legacy": self.legacy}


#: Either kind of calibration board.
Board = Chessboard | CharucoBoard


def parse_board_size(text: str, what: str = "--board") -> tuple[int, int]:
    """``"9x6"`` -> ``(9, 6)``."""
    parts = str(text).lower().replace("*", "x").split("x")
    try:
        if len(parts) != 2:
            raise ValueError
        a, b = int(parts[0]), int(parts[1])
    except ValueError:
        raise InputError(f"{what}: expected COLSxROWS such as 9x6, got {text!r}") from None
    if a < 2 or b < 2:
        raise InputError(f"{what}: both counts must be at least 2, got {text!r}")
    return a, b


def parse_square_size(text: str, what: str = "--square") -> tuple[float, float | None]:
    """``"25"`` -> ``(25.0, None)``; ``"21.167x21.125"`` -> ``(21.167, 21.125)`` (x then y), mm."""
    parts = str(text).lower().split("x")
    try:
        if len(parts) not in (1, 2):
            raise ValueError
        vals = [float(p) for p in parts]
    except ValueError:
        raise InputError(f"{what}: expected a size in mm such as 25 or 21.167x21.125, got {text!r}") from None
    if not all(np.isfinite(v) and v > 0 for v in vals):
        raise InputError(f"{what}: sizes must be positive, got {text!r}")
    return vals[0], (vals[1] if len(vals) == 2 else None)


# ---------------------------------------------------------------------------------- detections
@dataclass(frozen=True, eq=False)
class Detection:
    """A board found in one image.

    Attributes
    ----------
    image : str
        Label of the image (its path).
    image_size : (int, int)
        (width, height), px.
    corners_px : ndarray, shape (N, 2)
        Subpixel corners ``(u, v)``, px.
    ids : ndarray, shape (N,)
        Index of each corner in ``board.object_points()``.
    object_points_mm : ndarray, shape (N, 3)
        The same corners in the board frame, mm.
    method : str
        ``"sb"``, ``"classic"`` (both refined by cornerSubPix) or ``"charuco"``.
    """

    image: str
    image_size: tuple[int, int]
    corners_px: NDArray[np.float64]
    ids: NDArray[np.int64]
    object_points_mm: NDArray[np.float64]
    method: str

    def __post_init__(self) -> None:
        c = np.asarray(self.corners_px, dtype=np.float64).reshape(-1, 2)
        ids = np.asarray(self.ids, dtype=np.int64).ravel()
        obj = np.asarray(self.object_points_mm, dtype=np.float64).reshape(-1, 3)
        if not (c.shape[0] == ids.shape[0] == obj.shape[0]) or c.shape[0] < 4:
            raise InputError(f"{self.image}: detection needs >= 4 corners with as many ids and object points, "
                             f"got {c.shape[0]} corners, {ids.shape[0]} ids, {obj.shape[0]} object points")
        if not (np.all(np.isfinite(c)) and np.all(np.isfinite(obj))):
            raise InputError(f"{self.image}: detection holds NaN or infinite corners")
        for name, a in (("corners_px", c), ("ids", ids), ("object_points_mm", obj)):
            a.setflags(write=False)
            object.__setattr__(self, name, a)
        object.__setattr__(self, "image_size", (int(self.image_size[0]), int(self.image_size[1])))

    @property
    def n_corners(self) -> int:
        return int(self.corners_px.shape[0])


@dataclass(frozen=True)
class Rejection:
    """An image (or stereo pair) left out of a calibration, and why."""

    image: str
    reason: str

    def to_dict(self) -> dict[str, str]:
        return {"image": self.image, "reason": self.reason}


class BoardNotFoundError(InputError):
    """No usable board in an image; ``reason`` says what was seen."""

    def __init__(self, image: str, reason: str) -> None:
        super().__init__(f"{image}: {reason}")
        self.image = image
        self.reason = reason


# ---------------------------------------------------------------------------------- images
def load_gray(image: str | os.PathLike[str] | ArrayLike, label: str | None = None) -> tuple[NDArray[np.uint8], str]:
    """An 8-bit grey image from a file or an array, and its label.

    Colour is converted to grey; 16-bit images are scaled by their maximum.

    Raises
    ------
    InputError
        The file is missing or unreadable, or the array is not an image (names it).
    """
    from laserkit.images import read_image, to_gray

    if isinstance(image, (str, os.PathLike)):
        lab = label or str(Path(image))
        img = read_image(image, gray=True)
    else:
        lab = label or "image"
        img = np.asarray(image)
        if img.ndim not in (2, 3):
            raise InputError(f"{lab}: expected an image of shape (H, W) or (H, W, 3), got {img.shape}")
        try:
            img = to_gray(img)
        except InputError as exc:
            raise InputError(f"{lab}: {exc}") from None
    if img.dtype == np.uint8:
        return np.ascontiguousarray(img), lab
    if img.dtype == np.uint16:
        top = max(int(img.max()), 1)
        return np.clip(np.round(img.astype(np.float64) * (255.0 / top)), 0, 255).astype(np.uint8), lab
    raise InputError(f"{lab}: expected an 8- or 16-bit image, got dtype {img.dtype}")


def _subpix_half_window(corners: NDArray[np.float64], grid: tuple[int, int] | None, override: int | None) -> int:
    """Half-width (px) of the cornerSubPix window for a set of corners."""
    if override is not None:
        return int(override)
    c = corners.reshape(-1, 2)
    if grid is not None:
        cols, rows = grid
        g = c.reshape(rows, cols, 2)
        d = np.concatenate([np.linalg.norm(np.diff(g, axis=1), axis=2).ravel(),
                            np.linalg.norm(np.diff(g, axis=0), axis=2).ravel()])
        dmin = float(d.min())
    else:
        dd = np.linalg.norm(c[:, None, :] - c[None, :, :], axis=2)
        np.fill_diagonal(dd, np.inf)
        dmin = float(dd.min())
    return int(np.clip(int(SUBPIX_WINDOW_FRACTION * dmin), SUBPIX_WINDOW_MIN, SUBPIX_WINDOW_MAX))


def _refine(gray: NDArray[np.uint8], corners: NDArray[np.float64], half: int) -> NDArray[np.float64]:
    import cv2

    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, SUBPIX_MAX_ITER, SUBPIX_EPS_PX)
    c = np.ascontiguousarray(corners.reshape(-1, 1, 2), dtype=np.float32)
    return cv2.cornerSubPix(gray, c, (half, half), (-1, -1), crit).reshape(-1, 2).astype(np.float64)


def _canonical_order(corners: NDArray[np.float64]) -> NDArray[np.float64]:
    """Reverse a chessboard's corner list when its first corner is right-and-below its last."""
    first, last = corners[0], corners[-1]
    return corners[::-1].copy() if first.sum() > last.sum() else corners


def _find_classic(gray: NDArray[np.uint8], size: tuple[int, int], fast: bool = False) -> NDArray | None:
    import cv2

    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    if fast:
        flags |= cv2.CALIB_CB_FAST_CHECK
    ok, c = cv2.findChessboardCorners(gray, size, flags=flags)
    return c.reshape(-1, 2).astype(np.float64) if ok and c is not None else None


def _find_sb(gray: NDArray[np.uint8], size: tuple[int, int], exhaustive: bool = False) -> NDArray | None:
    import cv2

    # ACCURACY is not asked for since the corners are refined by cornerSubPix anyway.
    flags = cv2.CALIB_CB_EXHAUSTIVE if exhaustive else 0
    ok, c = cv2.findChessboardCornersSB(gray, size, flags=flags)
    return c.reshape(-1, 2).astype(np.float64) if ok and c is not None else None


def _sample(gray: NDArray[np.uint8], pts: NDArray[np.float64]) -> NDArray[np.float64]:
    """Bilinear grey values at points (..., 2) = (u, v); NaN outside the image."""
    from scipy.ndimage import map_coordinates

    flat = pts.reshape(-1, 2)
    h, w = gray.shape
    inside = (flat[:, 0] >= 0) & (flat[:, 0] <= w - 1) & (flat[:, 1] >= 0) & (flat[:, 1] <= h - 1)
    vals = map_coordinates(gray.astype(np.float64), [flat[:, 1], flat[:, 0]], order=1, mode="nearest")
    return np.where(inside, vals, np.nan).reshape(pts.shape[:-1])


def _x_corner_score(gray: NDArray[np.uint8], grid: NDArray[np.float64]) -> float:
    """How much the points one square beyond the last column of ``grid`` (rows, cols, 2) look
    like chessboard corners: the median over the column of the saddle contrast of the four
    quadrants, relative to the board's dark-light contrast; about 1 for a corner, 0 for the
    board's edge (one square and three white margin quadrants)."""
    last, prev = grid[:, -1], grid[:, -2]
    ex = last - prev                                   # one square along the rows
    ey = np.gradient(last, axis=0)                     # one square down the column
    pred = last + ex
    offs = np.array([0.2, 0.4])
    q = {}
    for name, (sx, sy) in {"tl": (-1, -1), "tr": (1, -1), "br": (1, 1), "bl": (-1, 1)}.items():
        pts = [pred + sx * a * ex + sy * b * ey for a in offs for b in offs]
        q[name] = np.mean(_sample(gray, np.stack(pts, axis=1)), axis=1)
    sides = (np.abs(q["tl"] - q["tr"]) + np.abs(q["br"] - q["bl"]) + np.abs(q["tl"] - q["bl"])
             + np.abs(q["tr"] - q["br"])) / 4
    diag = (np.abs(q["tl"] - q["br"]) + np.abs(q["tr"] - q["bl"])) / 2
    score = sides - diag
    ok = np.isfinite(score)
    if np.count_nonzero(ok) < max(2, score.size // 2):
        return 0.0
    centres = (grid[:-1, :-1] + grid[1:, 1:]) / 2
    vals = _sample(gray, centres)
    parity = (np.add.outer(np.arange(vals.shape[0]), np.arange(vals.shape[1])) % 2).astype(bool)
    contrast = abs(float(np.nanmean(vals[parity])) - float(np.nanmean(vals[~parity])))
    if not np.isfinite(contrast) or contrast < 10.0:
        return 0.0
    return float(np.median(score[ok]) / contrast)


def _board_continues(gray: NDArray[np.uint8], corners: NDArray[np.float64], board: Chessboard) -> bool:
    """True if the chessboard goes on beyond the corners found on some side (a larger board).

    The classic detector sometimes accepts a part of a larger board (10x7 corners of an 11x7
    board); such a detection is consistent in itself, but it means ``--board`` is wrong, and two
    cameras may pick different parts. Looking one square beyond each border for corner-like
    saddles costs a few samples (a second detector run would cost 0.2 s per image).
    """
    g = corners.reshape(board.rows, board.cols, 2)
    views = (g, g[:, ::-1], g.transpose(1, 0, 2), g[::-1].transpose(1, 0, 2))
    return any(_x_corner_score(gray, v) > 0.5 for v in views)


def _diagnose_chessboard(gray: NDArray[np.uint8], board: Chessboard) -> str:
    """Why no board of the requested size was found: try the sizes of the usual mistakes,
    larger ones first (a part of a larger board can pass for a smaller one)."""
    c, r = board.pattern_size
    candidates = [(c + 1, r + 1), (c + 1, r), (c, r + 1), (c - 1, r - 1), (c - 1, r), (c, r - 1)]
    for size in candidates:
        if min(size) < 2 or size in ((c, r), (r, c)):
            continue
        if _find_classic(gray, size, fast=True) is not None:
            return _wrong_count(size, board)
    return f"no chessboard with {c}x{r} inner corners found"


def _wrong_count(found: tuple[int, int], board: Chessboard) -> str:
    c, r = board.pattern_size
    return (f"wrong corner count: found a chessboard of {found[0]}x{found[1]} inner corners, expected {c}x{r} "
            "(--board counts inner corners, not squares; is part of the board hidden?)")


def _detect_chessboard(gray: NDArray[np.uint8], board: Chessboard, label: str,
                       subpix_window: int | None) -> Detection:
    size = board.pattern_size
    corners, method = _find_sb(gray, size), "sb"
    if corners is None:
        corners, method = _find_classic(gray, size), "classic"
    if corners is None:
        # The exhaustive SB search costs 3 times the plain one: only as the last resort.
        corners, method = _find_sb(gray, size, exhaustive=True), "sb"
    if corners is None:
        raise BoardNotFoundError(label, _diagnose_chessboard(gray, board))
    if _board_continues(gray, corners, board):
        c, r = board.pattern_size
        raise BoardNotFoundError(label, f"wrong corner count: the chessboard goes on beyond the {c}x{r} inner "
                                        "corners found (--board counts inner corners, not squares)")
    if corners.shape[0] != board.n_corners:  # pragma: no cover - OpenCV returns the full pattern or fails
        raise BoardNotFoundError(label, f"wrong corner count: {corners.shape[0]} corners, expected {board.n_corners}")
    half = _subpix_half_window(corners, size, subpix_window)
    corners = _canonical_order(_refine(gray, corners, half))
    h, w = gray.shape
    return Detection(label, (w, h), corners, np.arange(board.n_corners), board.object_points(), method)


def _detect_charuco(gray: NDArray[np.uint8], board: CharucoBoard, label: str) -> Detection:
    import cv2

    cvb = board.cv_board()
    det = cv2.aruco.CharucoDetector(cvb)
    ch_corners, ch_ids, _m_corners, m_ids = det.detectBoard(gray)
    n_markers = 0 if m_ids is None else int(np.asarray(m_ids).size)
    if n_markers == 0:
        raise BoardNotFoundError(label, f"no ArUco markers of {board.dictionary} found (no ChArUco board)")
    n = 0 if ch_ids is None else int(np.asarray(ch_ids).size)
    if n < CHARUCO_MIN_CORNERS:
        hint = ""
        if n == 0 and board.squares_y % 2 == 0:
            hint = (" (a board made with OpenCV < 4.6 or calib.io needs the legacy pattern: --legacy)"
                    if not board.legacy else " (is it really a legacy-pattern board?)")
        raise BoardNotFoundError(label, f"wrong corner count: {n_markers} markers but only {n} ChArUco corners, "
                                        f"need at least {CHARUCO_MIN_CORNERS}{hint}")
    ids = np.asarray(ch_ids, dtype=np.int64).ravel()
    corners = np.asarray(ch_corners, dtype=np.float64).reshape(-1, 2)
    if cvb.checkCharucoCornersCollinear(ids.astype(np.int32).reshape(-1, 1)):
        raise BoardNotFoundError(label, f"the {n} ChArUco corners found lie on one line (need a 2D spread)")
    order = np.argsort(ids)
    h, w = gray.shape
    return Detection(label, (w, h), corners[order], ids[order], board.object_points()[ids[order]], "charuco")


def detect_board(image: str | os.PathLike[str] | ArrayLike, board: Board, *, label: str | None = None,
                 subpix_window: int | None = None) -> Detection:
    """Find a calibration board in one image.

    Parameters
    ----------
    image : path or ndarray, shape (H, W) or (H, W, 3)
        An image file or an RGB / grey array (8 or 16 bit).
    board : Chessboard or CharucoBoard
    label : str, optional
        Name of the image in messages and results (default: the path, or ``"image"``).
    subpix_window : int, optional
        Half-width of the cornerSubPix window, px (chessboards); default: 0.4 of the smallest
        corner spacing, clipped to [2, 10].

    Returns
    -------
    Detection

    Raises
    ------
    BoardNotFoundError
        No board, a board with another corner count, too few ChArUco corners (says which).
    InputError
        The image is unreadable (names the file).
    """
    if not isinstance(board, (Chessboard, CharucoBoard)):
        raise InputError(f"board: expected a Chessboard or CharucoBoard, got {type(board).__name__}")
    if subpix_window is not None and (isinstance(subpix_window, bool) or not isinstance(subpix_window, int)
                                      or subpix_window < 1):
        raise InputError(f"subpix_window: expected a positive integer (px), got {subpix_window!r}")
    gray, lab = load_gray(image, label)
    if isinstance(board, Chessboard):
        return _detect_chessboard(gray, board, lab, subpix_window)
    return _detect_charuco(gray, board, lab)


def check_same_size(size: tuple[int, int], first: tuple[int, int], label: str, first_label: str) -> None:
    """Raise :class:`InputError` naming ``label`` when its (w, h) differs from the first image's."""
    if size != first:
        raise InputError(f"{label}: image is {size[0]}x{size[1]} px, but {first_label} is "
                         f"{first[0]}x{first[1]}: all images of a calibration must have one size")


def detect_boards(
    images: Sequence[str | os.PathLike[str] | ArrayLike],
    board: Board,
    *,
    labels: Sequence[str] | None = None,
    subpix_window: int | None = None,
    on_image: Callable[[int, int], None] | None = None,
) -> tuple[list[Detection | None], list[Rejection], tuple[int, int]]:
    """Find the board in every image of a set.

    Parameters
    ----------
    images : sequence of paths or arrays
    board : Chessboard or CharucoBoard
    labels : sequence of str, optional
        Names of the images (default: their paths, or ``image<k>``).
    subpix_window : int, optional
        See :func:`detect_board`.
    on_image : callable(done, total), optional
        Progress callback.

    Returns
    -------
    detections : list of Detection or None
        One entry per image, None where no usable board was found.
    rejected : list of Rejection
        The images without a board, and why.
    image_size : (int, int)
        (width, height) shared by all images, px.

    Raises
    ------
    InputError
        An image is unreadable, or the images differ in size (names the file); no images.
    """
    if len(images) == 0:
        raise InputError("no images given")
    if labels is not None and len(labels) != len(images):
        raise InputError(f"labels: expected {len(images)} labels, got {len(labels)}")
    first: tuple[tuple[int, int], str] | None = None
    dets: list[Detection | None] = []
    rejected: list[Rejection] = []
    for k, img in enumerate(images):
        default = str(Path(img)) if isinstance(img, (str, os.PathLike)) else f"image{k}"
        gray, lab = load_gray(img, labels[k] if labels is not None else default)
        size = (int(gray.shape[1]), int(gray.shape[0]))
        if first is None:
            first = (size, lab)
        check_same_size(size, first[0], lab, first[1])
        try:
            dets.append(detect_board(gray, board, label=lab, subpix_window=subpix_window))
        except BoardNotFoundError as exc:
            dets.append(None)
            rejected.append(Rejection(lab, exc.reason))
        if on_image is not None:
            on_image(k + 1, len(images))
    return dets, rejected, first[0] if first is not None else (0, 0)



def board_pose(detection: Detection, camera: Any) -> Any:
    """``cam_from_board`` (a Pose, mm) of a detected board from the calibrated camera
    (``cv2.solvePnP``, iterative, then Levenberg-Marquardt refinement).

    Raises
    ------
    InputError
        The detection comes from an image of another size than the camera's.
    EstimationError
        solvePnP failed, or put the board behind the camera.
    """
    import cv2

    from laserkit.errors import EstimationError
    from laserkit.geometry import Pose

    if tuple(detection.image_size) != (camera.width, camera.height):
        raise InputError(f"{detection.image}: image is {detection.image_size[0]}x{detection.image_size[1]} px, "
                         f"the camera {camera.name!r} is {camera.width}x{camera.height}")
    obj = np.ascontiguousarray(detection.object_points_mm, np.float64)
    img = np.ascontiguousarray(detection.corners_px, np.float64).reshape(-1, 1, 2)
    ok, rvec, tvec = cv2.solvePnP(obj, img, camera.K, camera.dist, flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok:
        raise EstimationError(f"{detection.image}: solvePnP found no board pose")
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, camera.K, camera.dist, rvec, tvec)
    pose = Pose.from_rotvec(np.ravel(rvec), np.ravel(tvec), "cam", "board")
    if pose.t_mm[2] <= 0:
        raise EstimationError(f"{detection.image}: solvePnP put the board behind the camera")
    return pose
