"""Cameras: :class:`Camera` (view and projection), :class:`SteadyCamera` (the movie's held
zoom) and :func:`parse_camera`, which makes a Camera of a spec such as ``top``,
``distance=30`` or ``{preset: top, distance: 30}``; the named views and the spec
grammar are in :mod:`taichi_school.cameras`."""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from ..cameras import (
    CAMERA_PRESETS,
    DEFAULT_CAMERA,
    FOV_RANGE,
    PROJECTIONS,
    CameraSpecError,
    camera_settings,
)
from ..errors import UsageError

#: SteadyCamera: zoom in (slowly) only when the cluster needs less than this
#: fraction of the held camera distance, by at most ZOOM_IN_RATE per frame.
ZOOM_IN_BELOW = 0.6
ZOOM_IN_RATE = 0.02


# --------------------------------------------------------------------------- camera

@dataclass(frozen=True)
class Camera:
    """Orbit camera around ``target`` (world +z is up; lengths in r_e, angles in degrees).

    The defaults are the ``default`` preset of
    :data:`~taichi_school.cameras.CAMERA_PRESETS`. An orthographic camera shows a view
    of half-height ``distance * tan(fov/2)``, so one set of numbers frames both
    projections alike. ``target`` or ``distance`` left ``None`` are filled in
    by :meth:`auto_fit` (the renderer does that for every frame).
    Azimuth -90, elevation 0 looks along +y with +x to the right and +z up;
    elevation 90 looks down with +x right, +y up (for azimuth -90).

    Parameters
    ----------
    projection : {"perspective", "orthographic"}, optional
    azimuth : float, optional
        Angle around +z from +x to the eye [degrees].
    elevation : float, optional
        Angle of the eye above the xy plane [degrees].
    distance : float or None, optional
        Eye-target distance [r_e].
    fov : float, optional
        Vertical field of view [degrees], inside
        :data:`~taichi_school.cameras.FOV_RANGE`.
    target : tuple of float (x, y, z) or None, optional
        The point looked at [r_e].
    margin : float, optional
        The fitted frame's room to spare [1] (1.06: 6 %).

    Raises
    ------
    ValueError
        When ``projection`` or ``fov`` is out of range.
    """
    projection: str = "perspective"
    azimuth: float = CAMERA_PRESETS[DEFAULT_CAMERA]["azimuth"]
    elevation: float = CAMERA_PRESETS[DEFAULT_CAMERA]["elevation"]
    distance: float | None = None
    fov: float = 30.0
    target: tuple[float, float, float] | None = None
    margin: float = 1.06

    def __post_init__(self):
        if self.projection not in PROJECTIONS.values():
            raise ValueError(f"camera projection {self.projection!r} is not 'perspective' or 'orthographic'")
        if not FOV_RANGE[0] < self.fov < FOV_RANGE[1]:
            raise ValueError(f"camera fov {self.fov} must be in ({FOV_RANGE[0]:g}, {FOV_RANGE[1]:g}) degrees")

    @property
    def orthographic(self) -> bool:
        """Whether the projection is orthographic."""
        return self.projection == "orthographic"

    def basis(self):
        """The camera's axes in world coordinates; the camera looks along -back.

        Returns
        -------
        right, up, back : numpy.ndarray, shape (3,)
            Unit vectors [1].
        """
        phi = math.radians(self.azimuth)
        theta = math.radians(self.elevation)
        back = np.array([math.cos(theta) * math.cos(phi), math.cos(theta) * math.sin(phi),
                         math.sin(theta)])
        right = np.array([-math.sin(phi), math.cos(phi), 0.0])
        up = np.cross(back, right)
        return right, up, back

    def eye(self) -> np.ndarray:
        """The world position of the eye: ``distance`` from ``target`` along back.

        Returns
        -------
        numpy.ndarray, shape (3,)
            The eye [r_e].

        Raises
        ------
        ValueError
            When ``target`` or ``distance`` is None (call :meth:`auto_fit` first).
        """
        if self.target is None or self.distance is None:
            raise ValueError("camera has no target/distance yet; call auto_fit first")
        return np.asarray(self.target, dtype=np.float64) + self.distance * self.basis()[2]

    def view_matrix(self) -> np.ndarray:
        """World -> camera matrix (x right, y up, z towards the viewer).

        Returns
        -------
        numpy.ndarray, shape (4, 4)
            Acts on homogeneous world coordinates (x, y, z, 1) [r_e].
        """
        right, up, back = self.basis()
        eye = self.eye()
        V = np.eye(4)
        V[0, :3], V[1, :3], V[2, :3] = right, up, back
        V[:3, 3] = -V[:3, :3] @ eye
        return V

    def half_height(self) -> float:
        """Half the height of the view at the target's depth.

        Returns
        -------
        float
            distance * tan(fov/2) [r_e].
        """
        return float(self.distance) * math.tan(math.radians(self.fov) / 2.0)

    def projection_matrix(self, aspect: float, near: float = 0.01, far: float = 1000.0) -> np.ndarray:
        """OpenGL-style projection (camera -> clip).

        Parameters
        ----------
        aspect : float
            Picture width / height [1].
        near, far : float, optional
            Clip distances [r_e].

        Returns
        -------
        numpy.ndarray, shape (4, 4)
        """
        P = np.zeros((4, 4))
        if self.orthographic:
            half_height = self.half_height()
            P[0, 0] = 1.0 / (half_height * aspect)
            P[1, 1] = 1.0 / half_height
            P[2, 2] = -2.0 / (far - near)
            P[2, 3] = -(far + near) / (far - near)
            P[3, 3] = 1.0
        else:
            f = 1.0 / math.tan(math.radians(self.fov) / 2.0)
            P[0, 0] = f / aspect
            P[1, 1] = f
            P[2, 2] = (far + near) / (near - far)
            P[2, 3] = 2.0 * far * near / (near - far)
            P[3, 2] = -1.0
        return P

    def screen_matrix(self, width: int, height: int):
        """World -> pixel matrix of a picture of ``width`` x ``height`` pixels.

        Pixel (0, 0) is the top-left corner; ``depth`` is the distance along
        the view direction; ``w`` is 1 (orthographic) or the depth (perspective).

        Parameters
        ----------
        width, height : int
            Picture size [pixels].

        Returns
        -------
        S : numpy.ndarray, shape (4, 4)
            Its rows map world (x, y, z, 1) to (px*w, py*w, depth, w) [pixels].
        focal : float
            Pixels per world unit at w = 1 [pixels/r_e].
        """
        V = self.view_matrix()
        cx, cy = width / 2.0, height / 2.0
        S = np.zeros((4, 4))
        if self.orthographic:
            focal = (height / 2.0) / self.half_height()
            S[0] = focal * V[0]
            S[0, 3] += cx
            S[1] = -focal * V[1]
            S[1, 3] += cy
            S[2] = -V[2]
            S[3, 3] = 1.0
        else:
            focal = (height / 2.0) / math.tan(math.radians(self.fov) / 2.0)
            S[0] = focal * V[0] - cx * V[2]
            S[1] = -focal * V[1] - cy * V[2]
            S[2] = -V[2]
            S[3] = -V[2]
        return S, focal

    def auto_fit(self, points, aspect: float, pad: float = 0.0, force: bool = False) -> "Camera":
        """A copy with ``target``/``distance`` (those None, or all if ``force``) framing ``points``.

        The frame holds every point with ``pad`` to spare, times ``margin``.

        Parameters
        ----------
        points : array_like, shape (N, 3)
            World positions [r_e]; non-finite rows are ignored.
        aspect : float
            Picture width / height [1].
        pad : float, optional
            Room around each point [r_e] (the arrows' reach).
        force : bool, optional
            Fit both ``target`` and ``distance`` even when they are set.

        Returns
        -------
        Camera
            The fitted copy.
        """
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        if not np.isfinite(pts).all():
            pts = pts[np.all(np.isfinite(pts), axis=1)]
        if pts.shape[0] == 0:
            pts = np.zeros((1, 3))
        right, up, back = self.basis()
        R = np.stack([right, up, back])
        c = np.ascontiguousarray(R @ pts.T)  # camera-axis coordinates, (3, N)
        fit_target = self.target is None or force
        fit_distance = self.distance is None or force
        if fit_target:
            mid = 0.5 * (c.min(axis=1) + c.max(axis=1))
        else:
            mid = R @ np.asarray(self.target, dtype=np.float64)
        t_half = math.tan(math.radians(self.fov) / 2.0)
        ty = t_half / self.margin
        tx = ty * aspect
        lo, hi = c.min(axis=1), c.max(axis=1)
        if self.orthographic:
            if fit_target:
                mid = 0.5 * (lo + hi)
            half_height = max(float(np.max(np.abs(c[1] - mid[1]))) + pad,
                              (float(np.max(np.abs(c[0] - mid[0]))) + pad) / aspect,
                              1e-6) * self.margin
            distance = half_height / t_half if fit_distance else float(self.distance)
        else:
            # the eye at camera-axis depth z_e sees a point (x, y, z) with
            # |x - m_x| + pad <= tx (z_e - z) (same for y): four linear bounds,
            # so the maxima below give the tight fit in closed form, and
            # m_x, m_y that make opposite bounds equal centre the picture
            z = c[2]
            xp = float(np.max(z + c[0] / tx)) + pad / tx
            xm = float(np.max(z - c[0] / tx)) + pad / tx
            yp = float(np.max(z + c[1] / ty)) + pad / ty
            ym = float(np.max(z - c[1] / ty)) + pad / ty
            if fit_target:
                mid = np.array([0.5 * tx * (xp - xm), 0.5 * ty * (yp - ym), 0.5 * (lo[2] + hi[2])])
            if fit_distance:
                z_eye = max(xp - mid[0] / tx, xm + mid[0] / tx, yp - mid[1] / ty, ym + mid[1] / ty,
                            hi[2] + 2.0 * pad + 1e-3)
                distance = max(z_eye - mid[2], 1e-3)
            else:
                distance = float(self.distance)
        target = tuple(float(t) for t in R.T @ mid) if fit_target else self.target
        return replace(self, target=target, distance=float(distance))


# --------------------------------------------------------------------------- the movie camera

class SteadyCamera:
    """A movie camera whose zoom is fitted once and then held, re-centred every frame.

    Parameters
    ----------
    camera : Camera, optional
        The view (azimuth, elevation, projection, fov); with an explicit
        ``distance`` that distance is used for every frame, else it is fitted to the
        first frame and then kept, except that it grows at once when the cluster
        would leave the picture and shrinks by at most :data:`ZOOM_IN_RATE` per
        frame when the cluster needs less than :data:`ZOOM_IN_BELOW` of it.
        None is the default :class:`Camera`.
    distance : float, optional
        A held zoom to restore (a resumed run) [r_e]; ignored when not finite.
    """

    def __init__(self, camera: Camera | None = None, distance: float | None = None):
        self.camera = replace(camera or Camera(), target=None)
        self.fixed = self.camera.distance is not None
        self.distance = float(self.camera.distance) if self.fixed else (
            None if distance is None or not math.isfinite(distance) else float(distance))

    def frame(self, renderer, positions, L):
        """The relative positions and camera of one movie frame.

        Parameters
        ----------
        renderer : Renderer
            The renderer that will draw the frame (its ``prepare`` fits the view).
        positions : array_like, shape (N, 3)
            Positions [r_e] in the periodic box.
        L : float or None
            Side of the periodic box [r_e]; None for no box.

        Returns
        -------
        relative : numpy.ndarray, shape (N, 3)
            Unwrapped, centred positions [r_e].
        camera : Camera
            The camera with the held distance. Pass both to ``renderer.render`` with
            ``L=None``.
        """
        free = replace(self.camera, distance=None)
        relative, fitted = renderer.prepare(positions, None, L, free)
        if not self.fixed:
            need = float(fitted.distance)
            if self.distance is None or need > self.distance:
                self.distance = need
            elif need < ZOOM_IN_BELOW * self.distance:
                self.distance = max(need / ZOOM_IN_BELOW, self.distance * (1.0 - ZOOM_IN_RATE))
        return relative, replace(self.camera, distance=self.distance)


# --------------------------------------------------------------------------- parsing

def parse_camera(spec, option: str = "--camera") -> Camera:
    """A :class:`Camera` of a camera spec (see :mod:`taichi_school.cameras`).

    Parameters
    ----------
    spec : str, list of str, mapping or None
        ``--camera`` values (a string or a list of them: presets, projections,
        ``KEY=VALUE`` items) or a ``render.camera`` mapping; None gives the default view.
    option : str, optional
        The option named in error messages.

    Returns
    -------
    Camera

    Raises
    ------
    UsageError
        When the spec is bad; the message names ``option`` and the item.
    """
    try:
        return Camera(**camera_settings(spec))
    except CameraSpecError as exc:
        raise UsageError(f"{option} {exc.item!r}: {exc.reason}") from None


def parse_size(text, option: str = "--size") -> tuple[int, int] | None:
    """A picture size from text: ``"640x360"`` -> (640, 360).

    Parameters
    ----------
    text : str or None
        ``WIDTHxHEIGHT`` in pixels, each 16..16384; None stays None.
    option : str, optional
        The option named in error messages.

    Returns
    -------
    tuple of int (width, height) or None
        The size [pixels].

    Raises
    ------
    UsageError
        When ``text`` is not such a size.
    """
    if text is None:
        return None
    w, sep, h = str(text).lower().partition("x")
    try:
        size = (int(w), int(h))
    except ValueError:
        size = None
    if not sep or size is None or min(size) < 16 or max(size) > 16384:
        raise UsageError(f"{option} {text!r}: expected WIDTHxHEIGHT in pixels, e.g. 1280x720 "
                         "(each 16..16384)")
    return size
