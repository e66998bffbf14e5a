"""Point clouds of a scan and their PLY files.

A scan's cloud is in the belt frame at the first frame (DESIGN.md): x across the belt, y the
direction of travel, z up, mm. Besides the coordinates every point carries the frame it was
measured in, its image column and the stripe's peak height (DN).

PLY (Stanford polygon format), as written by :func:`write_ply`::

    ply
    format binary_little_endian 1.0        (or: format ascii 1.0)
    comment laserkit scan cloud: belt frame at frame 0, mm
    element vertex N
    property float x
    property float y
    property float z
    property int frame
    property int column
    property float intensity
    end_header

float32 coordinates keep 3e-5 mm at 300 mm, far below the measurement noise. :func:`read_ply`
reads these files back (and other vertex-only PLY files with x, y, z in ASCII or binary).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from laserkit.errors import InputError

__all__ = ["PointCloud", "write_ply", "read_ply"]

_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
    "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}


@dataclass(frozen=True, eq=False)
class PointCloud:
    """Points of a scan.

    Attributes
    ----------
    points_mm : ndarray, shape (N, 3)
        mm, belt frame at frame 0.
    frame : ndarray of int32, shape (N,)
        Index of the frame each point was measured in (-1 if unknown).
    column : ndarray of int32, shape (N,)
        Image column u of the point (-1 if unknown).
    intensity : ndarray of float32, shape (N,)
        Stripe peak above background, DN (NaN if unknown).
    """

    points_mm: NDArray[np.float64]
    frame: NDArray[np.int32]
    column: NDArray[np.int32]
    intensity: NDArray[np.float32]

    def __post_init__(self) -> None:
        p = np.asarray(self.points_mm, np.float64)
        if p.ndim != 2 or p.shape[1] != 3:
            raise InputError(f"PointCloud.points_mm: expected shape (N, 3), got {p.shape}")
        if not np.all(np.isfinite(p)):
            raise InputError("PointCloud.points_mm: holds NaN or infinite values")
        n = p.shape[0]
        object.__setattr__(self, "points_mm", p)
        for key, dt in (("frame", np.int32), ("column", np.int32), ("intensity", np.float32)):
            a = np.asarray(getattr(self, key), dt).ravel()
            if a.shape != (n,):
                raise InputError(f"PointCloud.{key}: expected shape ({n},), got {a.shape}")
            object.__setattr__(self, key, a)

    def __len__(self) -> int:
        return int(self.points_mm.shape[0])

    @classmethod
    def from_points(cls, points_mm: ArrayLike) -> PointCloud:
        """A cloud of bare points (frame and column -1, intensity NaN)."""
        p = np.asarray(points_mm, np.float64).reshape(-1, 3)
        n = p.shape[0]
        return cls(p, np.full(n, -1), np.full(n, -1), np.full(n, np.nan))

    @classmethod
    def from_grid(cls, points_mm: NDArray[np.float64], valid: NDArray[np.bool_], intensity: NDArray | None = None
                  ) -> PointCloud:
        """From per-frame, per-column points (F, W, 3) and their mask (F, W)."""
        fi, ci = np.nonzero(valid)
        inten = np.full(fi.shape, np.nan, np.float32) if intensity is None else np.asarray(intensity)[fi, ci]
        return cls(points_mm[fi, ci], fi, ci, inten)


def write_ply(path: str | os.PathLike[str], cloud: PointCloud | ArrayLike, *, binary: bool = True) -> Path:
    """Write a cloud (or bare points (N, 3)) as PLY, atomically.

    Parameters
    ----------
    path : path
    cloud : PointCloud or array_like, shape (N, 3)
    binary : bool
        binary_little_endian (default) or ASCII.
    """
    c = cloud if isinstance(cloud, PointCloud) else PointCloud.from_points(cloud)
    n = len(c)
    header = ("ply\n" + ("format binary_little_endian 1.0\n" if binary else "format ascii 1.0\n")
              + "comment laserkit scan cloud: belt frame at frame 0, mm\n"
              + f"element vertex {n}\nproperty float x\nproperty float y\nproperty float z\n"
              + "property int frame\nproperty int column\nproperty float intensity\nend_header\n")
    dt = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("frame", "<i4"), ("column", "<i4"),
                   ("intensity", "<f4")])
    rec = np.empty(n, dt)
    rec["x"], rec["y"], rec["z"] = c.points_mm[:, 0], c.points_mm[:, 1], c.points_mm[:, 2]
    rec["frame"], rec["column"], rec["intensity"] = c.frame, c.column, c.intensity
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(f".{p.name}.tmp")
    try:
        with open(tmp, "wb") as fh:
            fh.write(header.encode("ascii"))
            if binary:
                fh.write(rec.tobytes())
            else:
                lines = [f"{r[0]:.5f} {r[1]:.5f} {r[2]:.5f} {r[3]} {r[4]} {r[5]:.3f}" for r in rec.tolist()]
                fh.write(("\n".join(lines) + ("\n" if lines else "")).encode("ascii"))
        os.replace(tmp, p)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return p


def read_ply(path: str | os.PathLike[str]) -> PointCloud:
    """Read the vertices of a PLY file (ASCII or binary) with at least x, y, z.

    Raises
    ------
    InputError
        Naming the file: missing, not PLY, unsupported layout, truncated data.
    """
    p = Path(path)
    try:
        data = p.read_bytes()
    except FileNotFoundError:
        raise InputError(f"{p}: PLY file not found") from None
    except OSError as exc:
        raise InputError(f"{p}: cannot read PLY file: {exc}") from None
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise InputError(f"{p}: not a PLY file (no 'ply' magic or no end_header)")
    body_start = data.index(b"\n", end) + 1
    header = data[:end].decode("ascii", errors="replace").splitlines()
    fmt, n, props, in_vertex, elements_after = None, 0, [], False, False
    for line in header:
        t = line.split()
        if not t:
            continue
        if t[0] == "format":
            fmt = t[1]
        elif t[0] == "element":
            in_vertex = t[1] == "vertex"
            if in_vertex:
                n = int(t[2])
            elif n:
                elements_after = True
        elif t[0] == "property" and in_vertex:
            if t[1] == "list":
                raise InputError(f"{p}: list properties on vertices are not supported")
            if t[1] not in _PLY_TYPES:
                raise InputError(f"{p}: unknown PLY property type {t[1]!r}")
            props.append((t[2], _PLY_TYPES[t[1]]))
    names = [q[0] for q in props]
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise InputError(f"{p}: unsupported PLY format {fmt!r}")
    if not {"x", "y", "z"} <= set(names):
        raise InputError(f"{p}: PLY vertices need x, y, z properties, got {names}")
    body = data[body_start:]
    if fmt == "ascii":
        rows = body.decode("ascii", errors="replace").split("\n")[:n] if n else []
        try:
            arr = np.array([r.split()[: len(props)] for r in rows], dtype=np.float64).reshape(n, len(props))
        except ValueError:
            raise InputError(f"{p}: malformed or truncated ASCII PLY data (expected {n} vertices)") from None
        col = {name: arr[:, i] for i, name in enumerate(names)}
    else:
        order = "<" if fmt == "binary_little_endian" else ">"
        dt = np.dtype([(name, order + code) for name, code in props])
        if len(body) < n * dt.itemsize and not elements_after:
            raise InputError(f"{p}: truncated PLY data: {len(body)} bytes for {n} vertices of {dt.itemsize} bytes")
        rec = np.frombuffer(body[: n * dt.itemsize], dt, count=n)
        col = {name: rec[name].astype(np.float64) for name in names}
    pts = np.column_stack([col["x"], col["y"], col["z"]])
    frame = col.get("frame", np.full(n, -1)).astype(np.int32)
    column = col.get("column", np.full(n, -1)).astype(np.int32)
    inten = col.get("intensity", np.full(n, np.nan)).astype(np.float32)
    return PointCloud(pts, frame, column, inten)
