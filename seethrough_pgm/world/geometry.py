"""Pose helpers for the world convention: y up, floor at y = 0, metres.

An object's pose is its floor position ``(x, z)``, its azimuth ``theta`` about +y
(counter-clockwise seen from above, right-handed about +y) and a scale ``s``::

    X = R_y(theta) @ (s * k) + [x, 0, z]

Azimuth 0: the object's front faces -z; its own right side is +x.
"""

from __future__ import annotations

import numpy as np

__all__ = ["rot_y", "object_to_world", "world_to_object", "wrap_angle", "front_direction"]


def rot_y(theta: float | np.ndarray) -> np.ndarray:
    """Rotation about +y, ``[[c, 0, s], [0, 1, 0], [-s, 0, c]]``.

    Parameters
    ----------
    theta : float or array
        Angle(s) in radians; an array of shape ``[...]`` gives ``[..., 3, 3]``.

    Examples
    --------
    >>> import numpy as np
    >>> np.round(rot_y(np.pi / 2) @ [0.0, 0.0, 1.0], 6).tolist()
    [1.0, 0.0, 0.0]
    """
    t = np.asarray(theta, dtype=float)
    c, s = np.cos(t), np.sin(t)
    o, z = np.ones_like(t), np.zeros_like(t)
    return np.stack(
        [np.stack([c, z, s], -1), np.stack([z, o, z], -1), np.stack([-s, z, c], -1)], -2
    )


def object_to_world(
    points: np.ndarray, x: float, z: float, theta: float, s: float = 1.0
) -> np.ndarray:
    """Map object-frame points ``[..., 3]`` to the world: ``R_y(theta) @ (s * k) + [x, 0, z]``."""
    p = np.asarray(points, dtype=float)
    return (s * p) @ np.ascontiguousarray(rot_y(theta).T) + np.array([x, 0.0, z])


def world_to_object(
    points: np.ndarray, x: float, z: float, theta: float, s: float = 1.0
) -> np.ndarray:
    """Inverse of :func:`object_to_world`."""
    p = np.asarray(points, dtype=float) - np.array([x, 0.0, z])
    return (p @ rot_y(theta)) / s


def wrap_angle(a: float | np.ndarray) -> np.ndarray | float:
    """Wrap angles to ``[-pi, pi)``."""
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def front_direction(theta: float | np.ndarray) -> np.ndarray:
    """Unit floor vector the object's front faces: ``R_y(theta) @ [0, 0, -1]``."""
    t = np.asarray(theta, dtype=float)
    return np.stack([-np.sin(t), np.zeros_like(t), -np.cos(t)], -1)
