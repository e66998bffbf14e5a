"""A physically based ray caster for laser scenes.

Every pixel's ray (through the distorted camera) meets the nearest surface; the surface is lit
by ambient light, point lights and lasers (with shadows from each emitter) and reflects as a
Lambertian surface of its albedo (plus an optional Phong highlight from point lights).

Image formation: a pixel's value is the scene radiance convolved with the optical PSF (a
Gaussian of ``sensor.blur_sigma_px``) and integrated over the pixel's area. For the smooth
part of the image (ambient and lamp light) this is done on the pixel grid (``cv2.GaussianBlur``
after ``samples_per_pixel``^2 rays per pixel). Laser light is a few pixels wide or less, where
sampling on the pixel grid would alias and bias spot and stripe centres, so it is pre-filtered
analytically: a laser's footprint on a locally flat surface is Gaussian in image coordinates,
and its convolution with the PSF and the pixel box (variance 1/12 px^2) is Gaussian too,
evaluated at the pixel centre (see :meth:`Beam.irradiance`). Where a laser falls across a
surface edge or a depth discontinuity, where that local model breaks down,
``sensor.laser_samples``^2 rays per pixel integrate the pixel box instead.

Signal units: the expected fraction of the full well, i.e. ``albedo * E / saturation_mw_mm2``
per channel for white light, and times the channel's spectral response for a laser.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from laserkit.camera import CameraModel
from laserkit.sim.lasers import Laser
from laserkit.sim.scene import Scene, SceneCamera
from laserkit.sim.sensor import blur, expose
from laserkit.sim.spectrum import mono_response, rgb_response

__all__ = ["Rendering", "render", "nearest_hit", "occluded", "shade", "View"]

_BLOCK = 1 << 17


@dataclass(frozen=True)
class Rendering:
    """A rendered frame.

    Attributes
    ----------
    image : ndarray, shape (H, W, 3) RGB or (H, W), uint8/uint16
        The noisy digital image (RGB channel order; OpenCV writes BGR).
    signal : ndarray, shape (H, W, C), float32
        Expected signal (fraction of full well) after blur, before noise and saturation.
    laser_signal : ndarray, shape (H, W, C), float32
        The lasers' part of ``signal``.
    depth_mm : ndarray, shape (H, W), float32
        Camera-frame z of the surface seen at (the sample nearest) each pixel centre; inf where
        nothing is hit.
    surface_index : ndarray, shape (H, W), int16
        Index into ``scene.surfaces`` of that surface; -1 where nothing is hit.
    laser_mask : ndarray, shape (H, W), bool
        Pixels near laser light (where it was evaluated).
    camera : SceneCamera
    """

    image: NDArray
    signal: NDArray[np.float32]
    laser_signal: NDArray[np.float32]
    depth_mm: NDArray[np.float32]
    surface_index: NDArray[np.int16]
    laser_mask: NDArray[np.bool_]
    camera: SceneCamera


@dataclass(frozen=True)
class View:
    """What :func:`shade` needs of the camera to pre-filter laser light."""

    model: CameraModel
    R_world_from_cam: NDArray[np.float64]
    blur_var_px2: float
    footprint_px: float = 1.0  # size of the area one ray stands for, px (1 / samples_per_pixel)


def nearest_hit(scene: Scene, origin: NDArray, dirs: NDArray) -> tuple[NDArray, NDArray]:
    """First surface along each ray.

    Parameters
    ----------
    origin : ndarray, shape (3,) or (N, 3)
        World frame, mm.
    dirs : ndarray, shape (N, 3)
        Unit directions, world frame.

    Returns
    -------
    t : ndarray, shape (N,)
        Distance to the hit, mm; inf where no surface is hit.
    index : ndarray of int16, shape (N,)
        Surface index, -1 where none.
    """
    n = dirs.shape[0]
    t_best = np.full(n, np.inf, dtype=dirs.dtype)
    idx = np.full(n, -1, dtype=np.int16)
    for i, s in enumerate(scene.surfaces):
        t = s.intersect(origin, dirs)
        closer = t < t_best
        t_best = np.where(closer, t, t_best)
        idx[closer] = i
    return t_best, idx


def occluded(scene: Scene, source_mm: NDArray, points: NDArray) -> NDArray[np.bool_]:
    """Whether the straight path from ``source_mm`` (3,) to each point (N, 3) is blocked."""
    if points.shape[0] == 0:
        return np.zeros(0, bool)
    v = points.astype(np.float64) - source_mm
    dist = np.linalg.norm(v, axis=1)
    dirs = v / np.maximum(dist, 1e-12)[:, None]
    t, _ = nearest_hit(scene, np.asarray(source_mm, np.float64), dirs)
    return t < dist - (1e-4 * dist + 1e-2)


def _channel_weights(scene: Scene, laser: Laser) -> NDArray[np.float32]:
    if scene.sensor.mono:
        return np.array([mono_response(laser.wavelength_nm)], np.float32)
    return rgb_response(laser.wavelength_nm)


def _pixel_derivatives(view: View, P: NDArray, normals: NDArray, dirs: NDArray, cam_center: NDArray
                       ) -> tuple[NDArray, NDArray]:
    """Motion (mm/px) of the surface point seen by a ray when the pixel moves by one in u or v.

    The ray is ``c + s D`` with ``D = R (x, y, 1)`` (undistorted normalised coordinates); the
    point on the tangent plane ``n . (X - P) = 0`` moves by ``s (dD - (n . dD) / (n . D) D)``.
    """
    R = view.R_world_from_cam.astype(P.dtype)
    d_cam = dirs @ R
    xy = d_cam[:, :2] / d_cam[:, 2:3]
    Jd = view.model._distortion_jacobian(xy.astype(np.float64))
    Jd[:, 0, :] *= view.model.fx
    Jd[:, 1, :] *= view.model.fy
    det = Jd[:, 0, 0] * Jd[:, 1, 1] - Jd[:, 0, 1] * Jd[:, 1, 0]
    # Inverse of d(u, v)/d(x, y): columns are d(x, y)/du and d(x, y)/dv.
    inv = np.empty_like(Jd)
    inv[:, 0, 0] = Jd[:, 1, 1] / det
    inv[:, 0, 1] = -Jd[:, 0, 1] / det
    inv[:, 1, 0] = -Jd[:, 1, 0] / det
    inv[:, 1, 1] = Jd[:, 0, 0] / det
    D = np.column_stack([xy, np.ones(xy.shape[0], P.dtype)]) @ R.T
    s = np.einsum("ij,ij->i", P - cam_center.astype(P.dtype), D) / np.einsum("ij,ij->i", D, D)
    nD = np.einsum("ij,ij->i", normals, D)
    out = []
    for col in (0, 1):
        dD = (inv[:, :, col].astype(P.dtype)) @ R[:, :2].T
        corr = np.einsum("ij,ij->i", normals, dD) / nD
        out.append(s[:, None] * (dD - corr[:, None] * D))
    return out[0], out[1]


def shade(
    scene: Scene,
    origin: NDArray,
    dirs: NDArray,
    view: View,
) -> tuple[NDArray[np.float32], NDArray[np.float32], NDArray, NDArray, NDArray[np.bool_]]:
    """Expected signal of rays from a camera.

    Parameters
    ----------
    scene : Scene
    origin : ndarray, shape (3,)
        Camera centre, world frame, mm.
    dirs : ndarray, shape (N, 3), float32
        Unit ray directions, world frame.
    view : View
        Camera model and orientation, and the image-space blur applied to laser light.

    Returns
    -------
    base : ndarray, shape (N, C)
        Ambient and lamp light (to be blurred on the pixel grid).
    laser : ndarray, shape (N, C)
        Laser light, already blurred.
    t : ndarray, shape (N,)
    index : ndarray, shape (N,)
    laser_near : ndarray of bool, shape (N,)
        Rays whose surface point lies near a laser's lit region.
    """
    sensor, light = scene.sensor, scene.lighting
    C = 1 if sensor.mono else 3
    n = dirs.shape[0]
    t, idx = nearest_hit(scene, origin, dirs)
    base = np.zeros((n, C), np.float32)
    laser_sig = np.zeros((n, C), np.float32)
    near_any = np.zeros(n, bool)
    hit = np.flatnonzero(idx >= 0)
    if hit.size == 0:
        return base, laser_sig, t, idx, near_any
    all_hit = hit.size == n
    d_hit = dirs if all_hit else dirs[hit]
    P = (origin.astype(dirs.dtype) + (t if all_hit else t[hit])[:, None] * d_hit).astype(np.float32)
    normals = np.empty_like(P)
    albedo = np.empty((hit.size, 3), np.float32)
    sid = idx[hit]
    groups = []
    for i, s in enumerate(scene.surfaces):
        m = sid == i
        if m.all():  # one surface fills the block: no masked copies
            groups.append((s, slice(None)))
        elif m.any():
            groups.append((s, m))
    for s, m in groups:
        normals[m] = s.normals(P[m])
    # Face the viewer: a surface is seen from the side the ray comes from.
    cos_view = np.einsum("ij,ij->i", normals, d_hit)
    flip = cos_view > 0
    normals[flip] *= -1
    for s, m in groups:
        if s.texture.sharp:
            # Average a sharp texture (a chessboard) over the sample's footprint.
            dPu, dPv = _pixel_derivatives(view, P[m], normals[m], d_hit[m], origin)
            albedo[m] = s.albedo(P[m], dPu * view.footprint_px, dPv * view.footprint_px)
        else:
            albedo[m] = s.albedo(P[m])
    inv_sat = np.float32(1.0 / sensor.saturation_mw_mm2)
    alb_c = albedo.mean(axis=1, keepdims=True) if C == 1 else albedo
    amb_rgb = light.ambient_rgb.mean(keepdims=True) if C == 1 else light.ambient_rgb
    out = alb_c * (np.float32(light.ambient_mw_mm2) * inv_sat) * amb_rgb[None, :]
    for pl in light.points:
        v = pl.position_mm.astype(np.float32) - P
        r2 = np.einsum("ij,ij->i", v, v)
        ldir = v / np.sqrt(r2)[:, None]
        cos_i = np.einsum("ij,ij->i", normals, ldir)
        E = np.where(cos_i > 0, pl.intensity_mw_sr * cos_i / r2, 0.0).astype(np.float32)
        if pl.shadows:
            lit = np.flatnonzero(E > 0)
            E[lit[occluded(scene, pl.position_mm, P[lit])]] = 0.0
        rgb = pl.rgb.mean(keepdims=True) if C == 1 else pl.rgb
        out += (alb_c * (E * inv_sat)[:, None]) * rgb[None, :]
        if pl.specular > 0:
            refl = 2 * cos_i[:, None] * normals - ldir
            cos_r = np.clip(-np.einsum("ij,ij->i", refl, d_hit), 0.0, 1.0)
            spec = pl.specular * (pl.shininess + 2) / 2 * cos_r**pl.shininess
            out += ((E * spec * inv_sat)[:, None] * rgb[None, :]).astype(np.float32)
    base[hit] = out
    if scene.lasers:
        # How far (mm) from a laser's lit region a pixel can still receive its blurred light.
        sigma_px = float(np.sqrt(view.blur_var_px2))
        px_angle = 1.0 / min(view.model.fx, view.model.fy)
        reach = (t[hit] * px_angle * (4.0 * sigma_px + 2.0) / np.maximum(np.abs(cos_view), 0.1)).astype(np.float32)
        lsig = np.zeros((hit.size, C), np.float32)
        # The block's bounding box: a beam whose ray passes far from it lights none of it
        # (most blocks of a frame with a few spots), so its per-pixel test is skipped.
        lo, hi, reach_max = P.min(axis=0), P.max(axis=0), float(reach.max())
        for laser in scene.lasers:
            if not laser.may_reach_box(lo, hi, reach_max):
                continue
            k = np.flatnonzero(laser.near(P, reach))
            if k.size == 0:
                continue
            near_any[hit[k]] = True
            dPu, dPv = _pixel_derivatives(view, P[k], normals[k], d_hit[k], origin)
            E = laser.irradiance(P[k], normals[k], dPu, dPv, view.blur_var_px2).astype(np.float32)
            lit = np.flatnonzero(E > 0)
            E[lit[occluded(scene, laser.origin_mm, P[k[lit]])]] = 0.0
            w = _channel_weights(scene, laser)
            # Reflectance at the laser's wavelength, from the RGB albedo weighted by the
            # channel responses at that wavelength.
            rgbw = rgb_response(laser.wavelength_nm)
            refl = (albedo[k] @ rgbw) / float(rgbw.sum())
            lsig[k] += (refl * E * inv_sat)[:, None] * w[None, :]
        laser_sig[hit] = lsig
    return base, laser_sig, t, idx, near_any


def _shade_blocks(scene: Scene, origin: NDArray, dirs: NDArray, view: View
                  ) -> tuple[NDArray[np.float32], NDArray[np.float32], NDArray, NDArray, NDArray[np.bool_]]:
    """:func:`shade` over blocks of rays: the temporaries of a block stay in cache (about twice
    as fast as one pass over a multi-megapixel frame) and memory stays bounded."""
    n = dirs.shape[0]
    C = 1 if scene.sensor.mono else 3
    base = np.empty((n, C), np.float32)
    las = np.empty((n, C), np.float32)
    t = np.empty(n, dirs.dtype)
    idx = np.empty(n, np.int16)
    near = np.empty(n, bool)
    for a in range(0, n, _BLOCK):
        b = min(a + _BLOCK, n)
        base[a:b], las[a:b], t[a:b], idx[a:b], near[a:b] = shade(scene, origin, dirs[a:b], view)
    return base, las, t, idx, near


def render(scene: Scene, camera: str | None = None, *, seed: int | None = None) -> Rendering:
    """Render one camera's image of the scene.

    Parameters
    ----------
    scene : Scene
    camera : str, optional
        Camera name (default: the scene's first camera).
    seed : int, optional
        Noise seed (default: the scene's seed); mixed with the camera's index so that the
        cameras of one scene get independent noise.

    Returns
    -------
    Rendering
    """
    cam = scene.camera(camera)
    model = cam.model
    sensor = scene.sensor
    s = sensor.samples_per_pixel
    H, W = model.height, model.width
    C = 1 if sensor.mono else 3
    R = cam.world_from_cam.R
    origin = cam.center_mm
    psf_var = sensor.blur_sigma_px**2
    # Laser light is pre-filtered by the PSF; at one ray per pixel also by the pixel box
    # (variance 1/12 px^2), with several rays per pixel their average integrates the box.
    view = View(model, R, psf_var + 1.0 / 12.0 if s == 1 else max(psf_var, 1e-6), 1.0 / s)
    dirs = model.ray_map(s).reshape(-1, 3) @ R.T.astype(np.float32)
    base, las, t, idx, near = _shade_blocks(scene, origin, dirs, view)
    base = base.reshape(H, s, W, s, C).mean(axis=(1, 3))
    las = las.reshape(H, s, W, s, C).mean(axis=(1, 3))
    # Depth and surface of the sample nearest each pixel's centre.
    t = t.reshape(H, s, W, s)[:, s // 2, :, s // 2]
    idx = idx.reshape(H, s, W, s)[:, s // 2, :, s // 2]
    zdir = model.ray_map(s)[s // 2 :: s, s // 2 :: s, 2]
    near_px = near.reshape(H, s, W, s).any(axis=(1, 3))
    depth = (t * zdir).astype(np.float32)
    if scene.lasers and sensor.laser_samples > s and near_px.any():
        edges = near_px & _geometry_edges(idx, depth)
        if edges.any():
            las = _laser_refine(scene, cam, las, edges, sensor.laser_samples, psf_var)
    sig = blur(base, sensor.blur_sigma_px) + las
    rng = np.random.default_rng(_mix_seed(scene.seed if seed is None else seed, scene, cam.name))
    image = expose(sig, sensor, rng)
    return Rendering(image, sig, las, depth, idx.astype(np.int16), near_px, cam)


def _geometry_edges(idx: NDArray, depth: NDArray, rel_jump: float = 0.005) -> NDArray[np.bool_]:
    """Pixels next to a change of surface or a depth discontinuity (dilated by 2 px): there the
    pre-filtered laser light, which assumes a locally flat surface, is replaced by an
    integration over the pixel."""
    import cv2

    e = np.zeros(idx.shape, bool)
    for axis in (0, 1):
        a = np.diff(idx, axis=axis) != 0
        with np.errstate(invalid="ignore"):
            dz = np.abs(np.diff(depth, axis=axis))
            ref = np.minimum(np.delete(depth, -1, axis=axis), np.delete(depth, 0, axis=axis))
            a |= ~(dz <= rel_jump * ref)  # also true where either side sees nothing (inf)
        if axis == 0:
            e[:-1] |= a
            e[1:] |= a
        else:
            e[:, :-1] |= a
            e[:, 1:] |= a
    return cv2.dilate(e.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)


def _laser_refine(scene: Scene, cam: SceneCamera, las: NDArray, mask: NDArray, ls: int, psf_var: float
                  ) -> NDArray:
    """Laser light at the masked pixels, averaged over ls x ls rays per pixel (integrating the
    pixel box exactly across surface edges and shadow boundaries), pre-filtered by the PSF."""
    model = cam.model
    R = cam.world_from_cam.R
    vv, uu = np.nonzero(mask)
    C = las.shape[2]
    offs = (np.arange(ls) + 0.5) / ls - 0.5
    ou, ov = np.meshgrid(offs, offs)
    sub = np.stack([uu[:, None] + ou.ravel()[None, :], vv[:, None] + ov.ravel()[None, :]], axis=-1)
    dirs = model.unproject(sub.reshape(-1, 2)).astype(np.float32) @ R.T.astype(np.float32)
    no_lamps = scene.replace(lighting=type(scene.lighting)(0.0))
    _, l2, _, _, _ = _shade_blocks(no_lamps, cam.center_mm, dirs, View(model, R, max(psf_var, 1e-6), 1.0 / ls))
    las = las.copy()
    las[vv, uu] = l2.reshape(-1, ls * ls, C).mean(axis=1)
    return las


def _mix_seed(seed: int, scene: Scene, camera_name: str) -> list[int]:
    index = [c.name for c in scene.cameras].index(camera_name)
    return [int(seed) & 0xFFFFFFFF, index, 0x1A5E]
