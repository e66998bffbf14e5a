"""Laser sources of the simulated scenes: Gaussian beams (pointers) and sheets (line lasers).

Irradiance is in mW/mm^2 on the lit surface, before shadows (the renderer tests those).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from laserkit.errors import InputError
from laserkit.geometry import normalize
from laserkit.sim.spectrum import wavelength_of

__all__ = ["Laser", "Beam", "Sheet"]


class Laser:
    """Base class: a monochromatic source at ``wavelength_nm`` with an emitter ``origin_mm``."""

    name: str
    wavelength_nm: float
    origin_mm: NDArray[np.float64]

    def irradiance(self, points: NDArray, normals: NDArray, dP_du: NDArray | None = None,
                   dP_dv: NDArray | None = None, blur_var_px2: float = 0.0) -> NDArray:  # pragma: no cover
        raise NotImplementedError

    def near(self, points: NDArray, reach_mm: NDArray) -> NDArray:  # pragma: no cover - abstract
        """Which points lie within ``reach_mm`` (N,) of the lit region (for supersampling)."""
        raise NotImplementedError

    def may_reach_box(self, lo: NDArray, hi: NDArray, reach_mm: float) -> bool:
        """Whether any point of the box ``[lo, hi]`` (3,) mm could be :meth:`near` this laser
        with a reach up to ``reach_mm``: a conservative test that lets the renderer skip blocks
        of pixels the laser cannot light. The default never skips."""
        return True


@dataclass(frozen=True)
class Beam(Laser):
    """A Gaussian beam (laser pointer).

    Parameters
    ----------
    origin_mm : ndarray, shape (3,)
        Emitter (and beam waist) position, world frame.
    direction : ndarray, shape (3,)
        Propagation direction (normalised).
    wavelength_nm : float
    power_mw : float
        Optical power.
    waist_radius_mm : float
        1/e^2 intensity radius at the waist.
    divergence_mrad : float
        Far-field half-angle of the 1/e^2 radius.
    waist_distance_mm : float
        Distance of the waist from the emitter along the beam.
    """

    origin_mm: NDArray[np.float64]
    direction: NDArray[np.float64]
    wavelength_nm: float = 650.0
    power_mw: float = 1.0
    waist_radius_mm: float = 1.0
    divergence_mrad: float = 0.5
    waist_distance_mm: float = 0.0
    name: str = "beam"

    def __post_init__(self) -> None:
        object.__setattr__(self, "origin_mm", np.asarray(self.origin_mm, np.float64).reshape(3))
        object.__setattr__(self, "direction", normalize(np.asarray(self.direction, np.float64).reshape(3),
                                                        f"beam {self.name} direction"))
        object.__setattr__(self, "wavelength_nm", wavelength_of(self.wavelength_nm))
        if self.power_mw < 0 or self.waist_radius_mm <= 0 or self.divergence_mrad < 0:
            raise InputError(f"beam {self.name}: power_mw >= 0, waist_radius_mm > 0, divergence_mrad >= 0 expected")

    def radius_at(self, z_mm: NDArray) -> NDArray:
        """1/e^2 radius (mm) at distance ``z_mm`` from the emitter."""
        dz = np.asarray(z_mm) - self.waist_distance_mm
        return np.sqrt(self.waist_radius_mm**2 + (1e-3 * self.divergence_mrad * dz) ** 2)

    def _axial(self, points: NDArray) -> tuple[NDArray, NDArray]:
        q = points - self.origin_mm.astype(points.dtype)
        z = q @ self.direction.astype(points.dtype)
        r2 = np.maximum(np.einsum("ij,ij->i", q, q) - z * z, 0.0)
        return z, r2

    def irradiance(
        self,
        points: NDArray,
        normals: NDArray,
        dP_du: NDArray | None = None,
        dP_dv: NDArray | None = None,
        blur_var_px2: float = 0.0,
    ) -> NDArray:
        """Irradiance (mW/mm^2) at surface points, optionally pre-filtered by the image blur.

        Parameters
        ----------
        points, normals : ndarray, shape (N, 3)
            Surface points (mm) and unit normals, world frame.
        dP_du, dP_dv : ndarray, shape (N, 3), optional
            Motion of the surface point per pixel step in u and v (mm/px). With them the
            returned value is the irradiance convolved with an isotropic Gaussian of variance
            ``blur_var_px2`` in the image (optical PSF plus pixel area), evaluated exactly for a
            locally flat surface: the beam's footprint is Gaussian in image coordinates, so the
            convolution is Gaussian too. This samples spots of any size without aliasing.
        blur_var_px2 : float
            Variance of the image-space blur, px^2.
        """
        q = points - self.origin_mm.astype(points.dtype)
        b = self.direction.astype(points.dtype)
        z = q @ b
        r_vec = q - z[:, None] * b[None, :]
        w = self.radius_at(z).astype(points.dtype)
        peak = 2.0 * self.power_mw / (np.pi * w * w)
        cos_inc = np.abs(normals @ b)
        if dP_du is None or dP_dv is None or blur_var_px2 <= 0:
            r2 = np.einsum("ij,ij->i", r_vec, r_vec)
            return np.where(z > 0, peak * np.exp(-2.0 * r2 / (w * w)) * cos_inc, 0.0)
        # M maps an image offset (px) to the change of the beam-perpendicular offset (mm).
        Mu = dP_du - (dP_du @ b)[:, None] * b[None, :]
        Mv = dP_dv - (dP_dv @ b)[:, None] * b[None, :]
        # The 2x2 algebra in float64: for a beam grazing a surface M is nearly singular and
        # float32 products of its inverse overflow.
        a11 = np.einsum("ij,ij->i", Mu, Mu).astype(np.float64)
        a12 = np.einsum("ij,ij->i", Mu, Mv).astype(np.float64)
        a22 = np.einsum("ij,ij->i", Mv, Mv).astype(np.float64)
        det_a = a11 * a22 - a12 * a12
        # A surface that contains the beam's direction (grazing: M singular) has an unbounded
        # footprint and no incidence (cos_inc = 0): no light, as the unfiltered formula says.
        ok = det_a > 1e-12 * np.maximum(a11 * a22, 1e-300)
        det_a = np.where(ok, det_a, 1.0)
        # Spot centre offset delta* = -(M^T M)^-1 M^T r0 (px).
        g1 = np.einsum("ij,ij->i", Mu, r_vec)
        g2 = np.einsum("ij,ij->i", Mv, r_vec)
        d1 = -(a22 * g1 - a12 * g2) / det_a
        d2 = -(-a12 * g1 + a11 * g2) / det_a
        # Footprint covariance in the image: S = (w^2 / 4) (M^T M)^-1; add the blur.
        k = (w * w / 4.0) / det_a
        s11, s12, s22 = k * a22, -k * a12, k * a11
        t11, t22 = s11 + blur_var_px2, s22 + blur_var_px2
        det_s = s11 * s22 - s12 * s12
        det_t = t11 * t22 - s12 * s12
        quad = (t22 * d1 * d1 - 2 * s12 * d1 * d2 + t11 * d2 * d2) / det_t
        gain = np.sqrt(np.maximum(det_s, 0.0) / det_t)
        return np.where((z > 0) & ok, peak * gain * np.exp(-0.5 * quad) * cos_inc, 0.0)

    def near(self, points: NDArray, reach_mm: NDArray) -> NDArray:
        z, r2 = self._axial(points)
        w = self.radius_at(z)
        return (z > 0) & (np.sqrt(r2) < 3.0 * w + reach_mm)

    def may_reach_box(self, lo: NDArray, hi: NDArray, reach_mm: float) -> bool:
        """Slab test of the beam's ray against the box grown by the largest distance at which
        :meth:`near` can still say yes (3 beam radii at the box's far corner plus the reach):
        a point near the beam lies in that grown box only if the ray passes through it."""
        lo, hi = np.asarray(lo, float), np.asarray(hi, float)
        corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        z_far = max(float(np.max((corners - self.origin_mm) @ self.direction)), 0.0)
        pad = 3.0 * float(self.radius_at(np.array(z_far))) + float(reach_mm)
        a, b = lo - pad, hi + pad
        t0, t1 = 0.0, np.inf
        for k in range(3):
            o, d = float(self.origin_mm[k]), float(self.direction[k])
            if abs(d) < 1e-12:
                if o < a[k] or o > b[k]:
                    return False
                continue
            ta, tb = (a[k] - o) / d, (b[k] - o) / d
            t0, t1 = max(t0, min(ta, tb)), min(t1, max(ta, tb))
            if t0 > t1:
                return False
        return True


@dataclass(frozen=True)
class Sheet(Laser):
    """A line laser: a fan of light in a plane, Gaussian across its thickness.

    Parameters
    ----------
    origin_mm : ndarray, shape (3,)
        Emitter position, world frame.
    direction : ndarray, shape (3,)
        Central ray of the fan.
    fan_axis : ndarray, shape (3,)
        In-plane direction across the fan (made orthogonal to ``direction``); the sheet's
        plane normal is ``direction x fan_axis``.
    fan_angle_deg : float
        Full opening angle of the fan; the line is uniform inside, with soft edges.
    power_mw : float
    thickness_mm : float
        1/e^2 half-thickness at the waist.
    divergence_mrad : float
        Half-angle growth of the half-thickness with range.
    waist_distance_mm : float
        Range of the thinnest part of the sheet (the line laser's focus).
    """

    origin_mm: NDArray[np.float64]
    direction: NDArray[np.float64]
    fan_axis: NDArray[np.float64]
    fan_angle_deg: float = 60.0
    wavelength_nm: float = 650.0
    power_mw: float = 5.0
    thickness_mm: float = 0.3
    divergence_mrad: float = 0.5
    waist_distance_mm: float = 300.0
    name: str = "sheet"

    def __post_init__(self) -> None:
        o = np.asarray(self.origin_mm, np.float64).reshape(3)
        c = normalize(np.asarray(self.direction, np.float64).reshape(3), f"sheet {self.name} direction")
        f = np.asarray(self.fan_axis, np.float64).reshape(3)
        f = f - (f @ c) * c
        f = normalize(f, f"sheet {self.name} fan_axis (parallel to direction?)")
        object.__setattr__(self, "origin_mm", o)
        object.__setattr__(self, "direction", c)
        object.__setattr__(self, "fan_axis", f)
        object.__setattr__(self, "wavelength_nm", wavelength_of(self.wavelength_nm))
        if not 0 < self.fan_angle_deg < 180 or self.thickness_mm <= 0 or self.power_mw < 0:
            raise InputError(f"sheet {self.name}: 0 < fan_angle_deg < 180, thickness_mm > 0, power_mw >= 0 expected")

    @property
    def normal(self) -> NDArray[np.float64]:
        """Unit normal of the sheet's plane (world frame)."""
        return np.cross(self.direction, self.fan_axis)

    def half_thickness_at(self, range_mm: NDArray) -> NDArray:
        dr = np.asarray(range_mm) - self.waist_distance_mm
        return np.sqrt(self.thickness_mm**2 + (1e-3 * self.divergence_mrad * dr) ** 2)

    def _coords(self, points: NDArray) -> tuple[NDArray, NDArray, NDArray, NDArray]:
        q = points - self.origin_mm.astype(points.dtype)
        x = q @ self.normal.astype(points.dtype)
        a = q @ self.direction.astype(points.dtype)
        b = q @ self.fan_axis.astype(points.dtype)
        rho = np.sqrt(a * a + b * b)
        phi = np.arctan2(b, a)
        return x, a, rho, phi

    def irradiance(
        self,
        points: NDArray,
        normals: NDArray,
        dP_du: NDArray | None = None,
        dP_dv: NDArray | None = None,
        blur_var_px2: float = 0.0,
    ) -> NDArray:
        """Irradiance (mW/mm^2), optionally pre-filtered by the image blur (see :meth:`Beam.irradiance`).

        Across the sheet the light is Gaussian in the distance ``x`` from its plane; on a locally
        flat surface ``x`` changes linearly in the image, so the blurred profile is Gaussian with
        the variances added.
        """
        x, a, rho, phi = self._coords(points)
        fan = np.radians(self.fan_angle_deg)
        w = self.half_thickness_at(rho).astype(points.dtype)
        # Uniform fan with a smooth edge over the outer 3 % of the half-angle.
        edge = np.clip((fan / 2 - np.abs(phi)) / (0.03 * fan / 2), 0.0, 1.0)
        edge = edge * edge * (3 - 2 * edge)
        s2 = w * w / 4.0
        if dP_du is not None and dP_dv is not None and blur_var_px2 > 0:
            m = self.normal.astype(points.dtype)
            gu, gv = dP_du @ m, dP_dv @ m
            s2b = s2 + blur_var_px2 * (gu * gu + gv * gv)
        else:
            s2b = s2
        with np.errstate(divide="ignore", invalid="ignore"):
            line_density = self.power_mw / (fan * np.maximum(rho, 1e-6))
            profile = np.sqrt(2.0 / np.pi) / w * np.sqrt(s2 / s2b) * np.exp(-0.5 * x * x / s2b)
            prop = (points - self.origin_mm.astype(points.dtype)) / np.maximum(
                np.sqrt(rho * rho + x * x), 1e-6
            )[:, None]
        cos_inc = np.abs(np.einsum("ij,ij->i", normals, prop))
        return np.where(a > 0, line_density * profile * edge * cos_inc, 0.0)

    def near(self, points: NDArray, reach_mm: NDArray) -> NDArray:
        x, a, rho, phi = self._coords(points)
        w = self.half_thickness_at(rho)
        return (a > 0) & (np.abs(x) < 3.0 * w + reach_mm) & (np.abs(phi) < np.radians(self.fan_angle_deg) / 2 * 1.01)
