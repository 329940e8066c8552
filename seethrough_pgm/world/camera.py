"""Pinhole camera over the world frame (y up, floor y = 0, metres).

The camera uses OpenCV axes (x right, y down, z forward) and stores the world-to-camera
transform: ``x_cam = R @ X + t``. Pixel centres sit at integer coordinates, so the image
spans ``u in [-0.5, width - 0.5]``.

With ``yaw_deg = 0`` the camera looks along world +z, so a chair at azimuth 0 (front facing
-z) shows its front; positive yaw turns the view counter-clockwise seen from above, the same
sense as object azimuths. Positive pitch looks down; positive roll turns the camera
clockwise about its viewing direction (the image content turns counter-clockwise).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from seethrough_pgm import images
from seethrough_pgm.world.geometry import rot_y
from seethrough_pgm.world.readers import SchemaError, check_schema_tag, read_array, read_int

__all__ = ["Camera", "DEFAULT_EYE_HEIGHT", "DEFAULT_PITCH_DEG", "DEFAULT_FOV_DEG"]

#: The paper's eye height (metres).
DEFAULT_EYE_HEIGHT = 1.8
#: Default downward pitch: "looking slightly down".
DEFAULT_PITCH_DEG = 15.0
#: Default horizontal field of view.
DEFAULT_FOV_DEG = 60.0

# Camera-to-world for yaw = pitch = roll = 0: columns are camera x (right), y (down),
# z (forward) in world coordinates.
_BASE_C2W = np.array([[-1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 1.0]])


def _rx(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _rz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float, order="C")
    a.setflags(write=False)
    return a


def _check_size(width: Any, height: Any) -> tuple[int, int]:
    MAX_IMAGE_PIXELS, MAX_IMAGE_SIDE = images.MAX_IMAGE_PIXELS, images.MAX_IMAGE_SIDE
    for name, v in (("width", width), ("height", height)):
        try:
            ok = not isinstance(v, bool) and float(v).is_integer() and int(v) >= 1
        except (TypeError, ValueError, OverflowError):
            ok = False
        if not ok:
            raise ValueError(
                f"camera {name} must be a positive integer number of pixels, got {v!r}"
                + ("; the eye height is height_m" if name == "height" else "")
            )
        if int(v) > MAX_IMAGE_SIDE:
            raise ValueError(f"camera {name} {v!r} exceeds the largest image side, {MAX_IMAGE_SIDE} px")
    if int(width) * int(height) > MAX_IMAGE_PIXELS:
        raise ValueError(f"camera size {int(width)}x{int(height)} exceeds the largest image, "
                         f"{MAX_IMAGE_PIXELS / 1e6:.0f} Mpx")
    return int(width), int(height)


@dataclass(frozen=True, eq=False)
class Camera:
    """A pinhole camera: intrinsics ``K`` and world-to-camera ``R``, ``t``.

    Parameters
    ----------
    width, height : int
        Image size in pixels.
    K : array [3, 3]
        Intrinsics; pixel centres at integer coordinates.
    R : array [3, 3]
        World-to-camera rotation (OpenCV axes).
    t : array [3]
        World-to-camera translation: ``x_cam = R @ X + t``.

    Examples
    --------
    >>> cam = Camera.look(height_m=1.8, pitch_deg=20, fov_deg=60)
    >>> bool(abs(cam.center[1] - 1.8) < 1e-12)
    True
    >>> uv = cam.project([0.0, 0.0, 4.0])
    >>> X = cam.ground_points(uv)
    >>> np.allclose(X, [0.0, 0.0, 4.0])
    True
    """

    width: int
    height: int
    K: np.ndarray
    R: np.ndarray
    t: np.ndarray

    def __post_init__(self) -> None:
        w, h = _check_size(self.width, self.height)
        K, R, t = np.asarray(self.K, float), np.asarray(self.R, float), np.asarray(self.t, float)
        for name, a, shape in (("K", K, (3, 3)), ("R", R, (3, 3)), ("t", t, (3,))):
            if a.shape != shape:
                raise ValueError(f"camera {name} must have shape {shape}, got {a.shape}")
            if not np.all(np.isfinite(a)):
                raise ValueError(f"camera {name} has non-finite entries")
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
            raise ValueError("camera R must be a rotation matrix (orthonormal, det +1)")
        if K[0, 0] <= 0 or K[1, 1] <= 0 or abs(K[2, 2] - 1) > 1e-9 or np.any(K[2, :2] != 0):
            raise ValueError(f"camera K must be [[fx,s,cx],[0,fy,cy],[0,0,1]] with fx, fy > 0, got {K.tolist()}")
        if np.linalg.cond(K) > 1e12:  # rays need K^-1
            raise ValueError(f"camera K is numerically singular (condition number "
                             f"{np.linalg.cond(K):.3g}), got {K.tolist()}")
        object.__setattr__(self, "width", w)
        object.__setattr__(self, "height", h)
        object.__setattr__(self, "K", _readonly(K))
        object.__setattr__(self, "R", _readonly(R))
        object.__setattr__(self, "t", _readonly(t))

    # ---------------------------------------------------------------- constructors
    @classmethod
    def look(
        cls,
        height_m: float = DEFAULT_EYE_HEIGHT,
        pitch_deg: float = DEFAULT_PITCH_DEG,
        roll_deg: float = 0.0,
        yaw_deg: float = 0.0,
        fov_deg: float = DEFAULT_FOV_DEG,
        width: int = 320,
        height: int = 240,
        x: float = 0.0,
        z: float = 0.0,
    ) -> Camera:
        """A camera at ``(x, height_m, z)`` with the given yaw, pitch (down positive) and roll.

        Parameters
        ----------
        height_m : float
            Eye height above the floor in metres (the image height is ``height``).
        pitch_deg, roll_deg, yaw_deg : float
            Orientation in degrees; see the module docstring for the senses.
        fov_deg : float
            Horizontal field of view in degrees, in (0, 180).
        width, height : int
            Image size in pixels.
        x, z : float
            Floor position of the camera.
        """
        w, h = _check_size(width, height)
        if not 0 < fov_deg < 180:
            raise ValueError(f"fov_deg must be in (0, 180), got {fov_deg}")
        f = (w / 2.0) / math.tan(math.radians(fov_deg) / 2.0)
        K = np.array([[f, 0.0, (w - 1) / 2.0], [0.0, f, (h - 1) / 2.0], [0.0, 0.0, 1.0]])
        return cls._from_angles(K, w, h, height_m, pitch_deg, roll_deg, yaw_deg, x, z)

    @classmethod
    def from_intrinsics(
        cls,
        K: np.ndarray,
        width: int,
        height: int,
        pitch_deg: float = DEFAULT_PITCH_DEG,
        height_m: float = DEFAULT_EYE_HEIGHT,
        roll_deg: float = 0.0,
        yaw_deg: float = 0.0,
        x: float = 0.0,
        z: float = 0.0,
    ) -> Camera:
        """A camera from a bare intrinsics matrix (``cam_K.txt``) plus an orientation.

        Parameters
        ----------
        K : array [3, 3]
            Intrinsics in pixels.
        width, height : int
            Image size in pixels.
        pitch_deg, height_m, roll_deg, yaw_deg, x, z
            As in :meth:`look`.
        """
        return cls._from_angles(
            np.asarray(K, float), width, height, height_m, pitch_deg, roll_deg, yaw_deg, x, z
        )

    @classmethod
    def _from_angles(cls, K, w, h, height_m, pitch_deg, roll_deg, yaw_deg, x, z) -> Camera:
        for name, v in (("height_m", height_m), ("pitch_deg", pitch_deg), ("roll_deg", roll_deg),
                        ("yaw_deg", yaw_deg), ("x", x), ("z", z)):
            if not np.isfinite(v):
                raise ValueError(f"{name} must be finite, got {v}")
        c2w = (
            rot_y(math.radians(yaw_deg))
            @ _BASE_C2W
            @ _rx(-math.radians(pitch_deg))
            @ _rz(math.radians(roll_deg))
        )
        R = c2w.T
        C = np.array([x, height_m, z], dtype=float)
        return cls(width=w, height=h, K=K, R=R, t=-R @ C)

    # ---------------------------------------------------------------- geometry
    @property
    def center(self) -> np.ndarray:
        """Camera centre in world coordinates, ``-R.T @ t``."""
        return -self.R.T @ self.t

    @property
    def size(self) -> tuple[int, int]:
        """``(width, height)``."""
        return self.width, self.height

    def to_camera(self, X: np.ndarray) -> np.ndarray:
        """World points ``[..., 3]`` to camera coordinates ``[..., 3]``."""
        # Contiguous copies: NumPy's matmul with a transposed 3x3 view is ~100x slower.
        return np.asarray(X, float) @ np.ascontiguousarray(self.R.T) + self.t

    def project(self, X: np.ndarray) -> np.ndarray:
        """Project world points ``[..., 3]`` to pixels ``[..., 2]``.

        Points on or behind the camera plane (z <= 0) give NaN.
        """
        Xc = self.to_camera(X)
        zc = Xc[..., 2:3]
        with np.errstate(divide="ignore", invalid="ignore"):
            uvw = Xc @ np.ascontiguousarray(self.K.T)
            uv = uvw[..., :2] / zc
        return np.where(zc > 1e-9, uv, np.nan)

    def depth(self, X: np.ndarray) -> np.ndarray:
        """Camera-frame z of world points ``[..., 3]`` (the depth a z-buffer stores)."""
        return self.to_camera(X)[..., 2]

    def rays(self, uv: np.ndarray) -> np.ndarray:
        """World-frame ray directions ``[..., 3]`` (camera z = 1 scaling) through pixels."""
        uv = np.asarray(uv, float)
        uv1 = np.concatenate([uv, np.ones(uv.shape[:-1] + (1,))], -1)
        M = np.ascontiguousarray((self.R.T @ np.linalg.inv(self.K)).T)
        return uv1 @ M  # R.T @ K^-1 @ [u, v, 1] for row vectors

    def ground_points(self, uv: np.ndarray) -> np.ndarray:
        """Intersect pixel rays ``[..., 2]`` with the floor y = 0; NaN where a ray misses it."""
        d = self.rays(uv)
        C = self.center
        with np.errstate(divide="ignore", invalid="ignore"):
            lam = -C[1] / d[..., 1]
        ok = np.isfinite(lam) & (lam > 0)
        X = C + lam[..., None] * d
        return np.where(ok[..., None], X, np.nan)

    def angles(self) -> dict[str, float]:
        """Recover ``yaw_deg``, ``pitch_deg``, ``roll_deg`` and ``height_m`` (inverse of :meth:`look`)."""
        c2w = self.R.T
        # c2w = Ry(yaw) B Rx(-p) Rz(r): forward = Ry(yaw) B Rx(-p) e_z.
        f = c2w[:, 2]
        pitch = math.asin(float(np.clip(-f[1], -1, 1)))
        yaw = math.atan2(f[0], f[2])
        rest = (rot_y(yaw) @ _BASE_C2W @ _rx(-pitch)).T @ c2w
        roll = math.atan2(rest[1, 0], rest[0, 0])
        return {
            "yaw_deg": math.degrees(yaw),
            "pitch_deg": math.degrees(pitch),
            "roll_deg": math.degrees(roll),
            "height_m": float(self.center[1]),
        }

    @property
    def fov_deg(self) -> float:
        """Horizontal field of view in degrees."""
        return math.degrees(2 * math.atan((self.width / 2.0) / self.K[0, 0]))

    def resized(self, width: int, height: int) -> Camera:
        """The same camera for an image resized to ``width x height`` (pixel centres kept)."""
        w, h = _check_size(width, height)
        sx, sy = w / self.width, h / self.height
        S = np.array([[sx, 0, 0.5 * sx - 0.5], [0, sy, 0.5 * sy - 0.5], [0, 0, 1.0]])
        return Camera(width=w, height=h, K=S @ self.K, R=self.R, t=self.t)

    def in_image(self, uv: np.ndarray) -> np.ndarray:
        """Whether pixels ``[..., 2]`` fall inside the image (NaN gives False)."""
        uv = np.asarray(uv, float)
        with np.errstate(invalid="ignore"):
            return (
                (uv[..., 0] >= -0.5)
                & (uv[..., 0] < self.width - 0.5)
                & (uv[..., 1] >= -0.5)
                & (uv[..., 1] < self.height - 0.5)
            )

    # ---------------------------------------------------------------- schema
    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict with keys ``width``, ``height``, ``K``, ``R``, ``t`` (plus a schema tag)."""
        return {
            "schema": "seethrough.camera",
            "version": 1,
            "width": self.width,
            "height": self.height,
            "K": self.K.tolist(),
            "R": self.R.tolist(),
            "t": self.t.tolist(),
        }

    @classmethod
    def from_dict(cls, d: Any, where: str = "camera") -> Camera:
        """Build and validate a camera from :meth:`to_dict` output.

        Raises
        ------
        SchemaError
            Naming the offending field, e.g. ``camera.K: expected shape (3, 3)``.
        """
        if not isinstance(d, dict):
            raise SchemaError(f"{where}: expected an object, got {type(d).__name__}")
        check_schema_tag(d, "seethrough.camera", where, required=False)
        w = read_int(d, "width", where, minimum=1)
        h = read_int(d, "height", where, minimum=1)
        K = read_array(d, "K", where, (3, 3))
        R = read_array(d, "R", where, (3, 3))
        t = read_array(d, "t", where, (3,))
        try:
            return cls(width=w, height=h, K=K, R=R, t=t)
        except ValueError as exc:
            msg = str(exc)
            field = next((f for f in ("K", "R", "t") if f"camera {f}" in msg), None)
            raise SchemaError(f"{where}.{field}: {msg}" if field else f"{where}: {msg}") from None

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Camera):
            return NotImplemented
        return (
            self.size == other.size
            and np.array_equal(self.K, other.K)
            and np.array_equal(self.R, other.R)
            and np.array_equal(self.t, other.t)
        )

    def __hash__(self) -> int:
        return hash((self.width, self.height, self.K.tobytes(), self.R.tobytes(), self.t.tobytes()))

    def __repr__(self) -> str:
        a = self.angles()
        return (
            f"Camera({self.width}x{self.height}, fx={self.K[0, 0]:.1f}, "
            f"height_m={a['height_m']:.3f}, pitch={a['pitch_deg']:.1f}, "
            f"roll={a['roll_deg']:.1f}, yaw={a['yaw_deg']:.1f})"
        )
