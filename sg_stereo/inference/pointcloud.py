"""Point clouds from disparity maps, PLY files and Middlebury calibration.

* :func:`disparity_to_point_cloud` (also :meth:`PredictionResult.point_cloud`): the left view's pixels as
  3D points, ``Z = fx * baseline / (d + doffs)`` (Middlebury's ``doffs``, the x-difference of the two
  principal points; 0 for rectified pairs with one principal point), ``X = (u - cx) Z / fx``,
  ``Y = (v - cy) Z / fy``, ``u`` the column and ``v`` the row; invalid pixels (non-finite disparity,
  ``d + doffs <= 0``) and far ones (``Z > max_depth``) are dropped;
* :func:`write_ply` / :func:`read_ply`: binary (or ASCII) PLY with ``x, y, z`` float32 and, when there
  are colours, ``red, green, blue`` uint8, written and read with the ``plyfile`` package
  (``pip install plyfile``, in the ``ply`` and ``dev`` extras);
* :func:`read_middlebury_calib`: a Middlebury ``calib.txt`` (``cam0=[f 0 cx; 0 f cy; 0 0 1]``,
  ``doffs=``, ``baseline=`` in mm) as a :class:`StereoCalibration` (baseline in **metres**).
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

import numpy as np

__all__ = ["PointCloud", "StereoCalibration", "disparity_to_point_cloud", "read_middlebury_calib", "read_ply", "write_ply"]


def _number(name: str, value: Any, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise TypeError(f"{name} must be a number, got {type(value).__name__}")
    value = float(value)
    if not math.isfinite(value) or (positive and value <= 0):
        raise ValueError(f"{name} must be a {'positive ' if positive else ''}finite number, got {value}")
    return value


@dataclass
class PointCloud:
    """3D points with optional colours; unpacks as ``xyz, rgb = cloud``.

    Attributes:
        xyz: ``float32 [N, 3]`` (the unit of the baseline).
        rgb: ``uint8 [N, 3]`` colours, or ``None``.
    """

    xyz: np.ndarray
    rgb: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.xyz = np.ascontiguousarray(self.xyz, dtype=np.float32).reshape(-1, 3)
        if self.rgb is not None:
            self.rgb = np.ascontiguousarray(self.rgb, dtype=np.uint8).reshape(-1, 3)
            if len(self.rgb) != len(self.xyz):
                raise ValueError(f"{len(self.xyz)} points but {len(self.rgb)} colours")

    def __len__(self) -> int:
        return len(self.xyz)

    def __iter__(self) -> Iterator[np.ndarray | None]:
        return iter((self.xyz, self.rgb))

    def write_ply(self, path: str | os.PathLike, binary: bool = True) -> Path:
        """Save as PLY (see :func:`write_ply`)."""
        return write_ply(path, self.xyz, self.rgb, binary=binary)


def disparity_to_point_cloud(disparity: np.ndarray, fx: float, fy: float, cx: float, cy: float, baseline: float,
                             doffs: float = 0.0, max_depth: float | None = None,
                             image: np.ndarray | None = None) -> PointCloud:
    """The 3D points of a left-view disparity map ``[H, W]`` (see the module docstring).

    Args:
        fx, fy: focal lengths in pixels; cx, cy: the principal point in pixels (column, row).
        baseline: the stereo baseline; the points are in its unit.
        doffs: added to the disparity before the division (Middlebury ``doffs``).
        max_depth: drop points with ``Z > max_depth``.
        image: ``uint8 [H, W, 3]`` colours (``rgb``); ``None`` gives a cloud without colours.
    """
    d = np.asarray(disparity, dtype=np.float64)
    if d.ndim != 2:
        raise ValueError(f"disparity must be [H, W], got shape {d.shape}")
    fx, fy = _number("fx", fx, True), _number("fy", fy, True)
    cx, cy = _number("cx", cx), _number("cy", cy)
    baseline, doffs = _number("baseline", baseline, True), _number("doffs", doffs)
    if max_depth is not None:
        max_depth = _number("max_depth", max_depth, True)
    if image is not None:
        image = np.asarray(image)
        if image.shape != d.shape + (3,) or image.dtype != np.uint8:
            raise ValueError(f"image must be uint8 {d.shape + (3,)} for this disparity map, got {image.dtype} {image.shape}")
    shifted = d + doffs
    with np.errstate(divide="ignore", invalid="ignore"):
        z = fx * baseline / shifted
    keep = np.isfinite(shifted) & (shifted > 0) & np.isfinite(z)
    if max_depth is not None:
        keep &= z <= max_depth
    v, u = np.nonzero(keep)
    z = z[v, u]
    xyz = np.stack([(u - cx) * z / fx, (v - cy) * z / fy, z], axis=1)
    return PointCloud(xyz.astype(np.float32), None if image is None else image[v, u])


# ============================================================================================
# PLY
# ============================================================================================
def _plyfile():
    try:
        import plyfile
    except ImportError:
        raise ImportError("PLY files need the plyfile package: pip install plyfile (or 'sg-stereo[ply]')") from None
    return plyfile


def write_ply(path: str | os.PathLike, xyz: np.ndarray, rgb: np.ndarray | None = None, binary: bool = True) -> Path:
    """Write points (``float32 x, y, z``) and optional colours (``uint8 red, green, blue``) as one PLY
    ``vertex`` element with ``plyfile``; binary little-endian by default, ASCII with ``binary=False``."""
    plyfile = _plyfile()
    cloud = PointCloud(xyz, rgb)
    fields = [("x", "f4"), ("y", "f4"), ("z", "f4")]
    if cloud.rgb is not None:
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    vertices = np.empty(len(cloud), dtype=fields)
    for k, name in enumerate("xyz"):
        vertices[name] = cloud.xyz[:, k]
    if cloud.rgb is not None:
        for k, name in enumerate(("red", "green", "blue")):
            vertices[name] = cloud.rgb[:, k]
    element = plyfile.PlyElement.describe(vertices, "vertex")
    path = Path(path)
    plyfile.PlyData([element], text=not binary, byte_order="<", comments=["written by sg_stereo"]).write(str(path))
    return path


def read_ply(path: str | os.PathLike) -> PointCloud:
    """Read the ``vertex`` element of a PLY file: ``x, y, z`` and, when present, ``red, green, blue``."""
    plyfile = _plyfile()
    try:
        data = plyfile.PlyData.read(str(path))
        vertex = data["vertex"]
    except (OSError, KeyError, ValueError, plyfile.PlyParseError) as exc:
        raise ValueError(f"{path}: cannot read a PLY point cloud: {exc}") from None
    names = {p.name for p in vertex.properties}
    if not {"x", "y", "z"} <= names:
        raise ValueError(f"{path}: the vertex element has no x, y, z properties")
    xyz = np.stack([np.asarray(vertex[n], dtype=np.float32) for n in "xyz"], axis=1)
    rgb = None
    if {"red", "green", "blue"} <= names:
        rgb = np.stack([np.asarray(vertex[n]) for n in ("red", "green", "blue")], axis=1).astype(np.uint8)
    return PointCloud(xyz, rgb)


# ============================================================================================
# Middlebury calibration
# ============================================================================================
@dataclass(frozen=True)
class StereoCalibration:
    """A rectified pair's intrinsics: focal lengths and principal point of the left camera (px), the
    baseline (metres) and ``doffs`` (px). ``width``/``height``/``ndisp`` when the file gives them."""

    fx: float
    fy: float
    cx: float
    cy: float
    baseline: float
    doffs: float = 0.0
    width: int | None = None
    height: int | None = None
    ndisp: int | None = None

    def scaled(self, factor: float) -> StereoCalibration:
        """The calibration of the images resized by ``factor`` (e.g. 0.25 for quarter resolution)."""
        f = _number("factor", factor, True)
        size = lambda v: None if v is None else int(round(v * f))  # noqa: E731
        return StereoCalibration(self.fx * f, self.fy * f, self.cx * f, self.cy * f, self.baseline, self.doffs * f,
                                 size(self.width), size(self.height), size(self.ndisp))


_MATRIX = re.compile(r"\[([^\]]*)\]")


def _camera(text: str, key: str, path: Any) -> np.ndarray:
    match = _MATRIX.fullmatch(text.strip())
    rows = [r.split() for r in match.group(1).split(";")] if match else []
    try:
        k = np.array(rows, dtype=np.float64)
    except ValueError:
        k = np.zeros(0)
    if k.shape != (3, 3):
        raise ValueError(f"{path}: {key} must be a 3x3 matrix [f 0 cx; 0 f cy; 0 0 1], got {text.strip()!r}")
    return k


def read_middlebury_calib(path: str | os.PathLike) -> StereoCalibration:
    """Read a Middlebury 2014 / 2021 ``calib.txt``: ``cam0`` (left intrinsics), ``doffs`` and ``baseline``
    (mm, returned in metres); ``width``, ``height`` and ``ndisp`` when present."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ValueError(f"{path}: cannot read the calibration: {exc.strerror or exc}") from None
    values: dict[str, str] = {}
    for line in text.splitlines():
        key, sep, value = line.partition("=")
        if sep:
            values[key.strip()] = value.strip()
    missing = [k for k in ("cam0", "baseline") if k not in values]
    if missing:
        raise ValueError(f"{path}: not a Middlebury calib.txt (no {', '.join(missing)}=)")
    k = _camera(values["cam0"], "cam0", path)

    def number(key: str, default: float | None = None) -> float | None:
        if key not in values:
            return default
        try:
            return float(values[key])
        except ValueError:
            raise ValueError(f"{path}: {key} must be a number, got {values[key]!r}") from None

    integer = lambda key: None if key not in values else int(number(key))  # noqa: E731
    return StereoCalibration(fx=float(k[0, 0]), fy=float(k[1, 1]), cx=float(k[0, 2]), cy=float(k[1, 2]),
                             baseline=number("baseline") / 1000.0, doffs=number("doffs", 0.0),
                             width=integer("width"), height=integer("height"), ndisp=integer("ndisp"))
