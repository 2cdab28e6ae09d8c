"""Argument validators. Each raises ``ValueError`` naming the argument and the offending value."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray


def _short(value: Any) -> str:
    text = np.array2string(np.asarray(value), precision=4, threshold=12) if not isinstance(value, str) else repr(value)
    return text if len(text) < 200 else text[:197] + "..."


def check_positive(name: str, value: float, *, allow_zero: bool = False) -> float:
    """Return ``value`` as float if it is finite and > 0 (>= 0 with ``allow_zero``)."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"{name} must be finite and {bound}, got {value!r}")
    return v


def check_in_range(name: str, value: float, low: float, high: float) -> float:
    """Return ``value`` as float if ``low <= value <= high``."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not (low <= v <= high):
        raise ValueError(f"{name} must lie in [{low}, {high}], got {value!r}")
    return v


def check_int_at_least(name: str, value: int, minimum: int) -> int:
    """Return ``value`` if it is an integer >= ``minimum``."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def check_vector(name: str, value: Any, size: int) -> NDArray[np.float64]:
    """Return ``value`` as a finite float array of shape (size,)."""
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (size,):
        raise ValueError(f"{name} must have shape ({size},), got shape {arr.shape}: {_short(value)}")
    if not np.isfinite(arr).all():  # the method: a third of np.all's overhead on a (3,) vector
        raise ValueError(f"{name} must be finite, got {_short(value)}")
    return arr


def check_points(name: str, value: Any) -> NDArray[np.float64]:
    """Return ``value`` as a finite float array of shape (N, 3)."""
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"{name} must have shape (N, 3), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains non-finite values: {_short(arr[~np.all(np.isfinite(arr), axis=1)][:3])}")
    return arr


def check_matrix(name: str, value: Any, shape: tuple[int, int]) -> NDArray[np.float64]:
    """Return ``value`` as a finite float array of the given shape."""
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {_short(arr)}")
    return arr


def check_covariance(name: str, value: Any, size: int) -> NDArray[np.float64]:
    """Return ``value`` if it is a symmetric positive semi-definite (size, size) matrix."""
    arr = check_matrix(name, value, (size, size))
    if not np.allclose(arr, arr.T, atol=1e-9 * max(1.0, float(np.abs(arr).max()))):
        raise ValueError(f"{name} must be symmetric, got {_short(arr)}")
    eig = np.linalg.eigvalsh(0.5 * (arr + arr.T))
    if eig.min() < -1e-12 * max(1.0, float(abs(eig).max())):
        raise ValueError(f"{name} must be positive semi-definite, smallest eigenvalue {eig.min():.3g}")
    return arr


def check_transform(name: str, value: Any) -> NDArray[np.float64]:
    """Return ``value`` if it is a 4x4 rigid transform (orthonormal rotation, det +1, last row 0 0 0 1)."""
    arr = check_matrix(name, value, (4, 4))
    if not np.allclose(arr[3], [0.0, 0.0, 0.0, 1.0], atol=1e-9):
        raise ValueError(f"{name} last row must be [0, 0, 0, 1], got {_short(arr[3])}")
    R = arr[:3, :3]
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
        raise ValueError(f"{name} rotation block is not a proper rotation: {_short(R)}")
    return arr


def check_quaternion(name: str, value: Any) -> NDArray[np.float64]:
    """Return ``value`` if it is a unit quaternion in scipy order (x, y, z, w)."""
    arr = check_vector(name, value, 4)
    norm = float(np.linalg.norm(arr))
    if abs(norm - 1.0) > 1e-6:
        raise ValueError(f"{name} must be a unit quaternion (x, y, z, w), got norm {norm:.6g}: {_short(arr)}")
    return arr


_F64 = np.dtype(np.float64)


def vector3_as_floats(name: str, value: Any) -> tuple[float, float, float]:
    """``check_vector(name, value, 3)`` as three Python floats, for hot loops.

    Fast path for finite float64 arrays of shape (3,); anything else (lists, other dtypes, a
    non-finite entry) goes through :func:`check_vector`, so the errors are the same.
    """
    if type(value) is np.ndarray and value.shape == (3,) and value.dtype == _F64:
        a, b, c = value.tolist()
        if math.isfinite(a) and math.isfinite(b) and math.isfinite(c):
            return a, b, c
    a, b, c = check_vector(name, value, 3).tolist()
    return a, b, c
