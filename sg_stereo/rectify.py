"""Rectification: make a pair from your own camera rows-aligned before the network sees it.

Stereo networks (and the disparity-bin convention of ``shared/DESIGN.md``) assume a *rectified* pair: a
scene point appears in the same image row in both views, shifted left in the right view by its disparity.
Raw frames of a stereo camera are not: the two cameras are rotated against each other and the lenses
distort. Two ways to fix that, both on OpenCV:

* **From a calibration** (:func:`rectify_pair`): a :class:`StereoRig` (``K1, D1, K2, D2, R, T`` in
  OpenCV's convention, ``X_right = R @ X_left + T``) read by :func:`load_calibration` from

  - OpenCV's own YAML / XML (``cv2.FileStorage``: ``K1``/``M1``/``cameraMatrix1``, ``D1``/``distCoeffs1``,
    the same for camera 2, ``R``, ``T``, optionally ``image_size`` / ``imageSize`` ``[width, height]``),
  - KITTI's ``calib_cam_to_cam.txt`` (cameras ``02`` and ``03``, the colour pair, by default),
  - Middlebury's ``calib.txt`` (an already rectified pair: the images are returned unchanged, with its
    ``doffs``);

  then ``cv2.stereoRectify`` (principal points made equal, ``CALIB_ZERO_DISPARITY``) and
  ``cv2.initUndistortRectifyMap`` + ``cv2.remap``. The result carries the rectified intrinsics and the
  baseline (:class:`~sg_stereo.inference.pointcloud.StereoCalibration`, in the unit of ``T``), so depth and
  point clouds of the rectified pair are metric.
* **Without a calibration** (:func:`rectify_uncalibrated`, ``rectify="auto"``): SIFT features matched with
  Lowe's ratio test, wrong matches dropped by RANSAC on a fundamental matrix, then two camera rotations
  (and a focal length) fitted so that the matches land in the same rows (the quasi-Euclidean model of
  Fusiello and Irsara). Depth of such a pair is not metric (the baseline is unknown); the disparities are
  those of the rectified views. Too few matches (a textureless or non-overlapping pair) raise a
  ``ValueError`` that says how many were found.

:func:`vertical_offset` measures what rectification fixes: the median ``|y_left - y_right|`` of matched
features (0 for a perfectly rectified pair).
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from .inference.pointcloud import StereoCalibration, read_middlebury_calib

__all__ = ["RectifiedPair", "StereoRig", "load_calibration", "map_disparity", "match_features", "read_kitti_calibration",
           "read_opencv_calibration", "rectify", "rectify_pair", "rectify_uncalibrated", "vertical_offset",
           "write_opencv_calibration"]

#: The fewest RANSAC inlier matches :func:`rectify_uncalibrated` accepts.
MIN_MATCHES = 30


# ============================================================================================
# Calibrations
# ============================================================================================
@dataclass(frozen=True)
class StereoRig:
    """The calibration of a stereo camera pair, in OpenCV's convention.

    Attributes:
        K1, K2: ``[3, 3]`` intrinsic matrices of the left and right camera (pixels).
        D1, D2: distortion coefficients (OpenCV order ``k1, k2, p1, p2[, k3, ...]``; zeros for none).
        R, T: rotation ``[3, 3]`` and translation ``[3]`` from the left camera's frame to the right one's,
            ``X_right = R @ X_left + T``; the baseline is ``|T|`` in the unit of ``T``.
        image_size: ``(width, height)`` the calibration was made at, or ``None``.
        source: where it came from (a path), for error messages.
        rectified: the pair is already rectified (Middlebury ``calib.txt``): :func:`rectify_pair` leaves the
            images as they are.
        doffs: for a rectified pair, the x-difference of the two principal points (``cx2 - cx1``, px).
    """

    K1: np.ndarray
    D1: np.ndarray
    K2: np.ndarray
    D2: np.ndarray
    R: np.ndarray
    T: np.ndarray
    image_size: tuple[int, int] | None = None
    source: str = "calibration"
    rectified: bool = False
    doffs: float = 0.0

    def __post_init__(self) -> None:
        where = self.source
        for name, shape in (("K1", (3, 3)), ("K2", (3, 3)), ("R", (3, 3))):
            value = np.asarray(getattr(self, name), dtype=np.float64)
            if value.shape != shape:
                raise ValueError(f"{where}: {name} must be a {shape[0]}x{shape[1]} matrix, got shape {value.shape}")
            object.__setattr__(self, name, value)
        for name in ("D1", "D2", "T"):
            object.__setattr__(self, name, np.asarray(getattr(self, name), dtype=np.float64).reshape(-1))
        if self.T.shape != (3,):
            raise ValueError(f"{where}: T must hold 3 numbers, got {self.T.size}")
        for name in ("D1", "D2"):
            if getattr(self, name).size not in (0, 4, 5, 8, 12, 14):
                raise ValueError(f"{where}: {name} must hold 4, 5, 8, 12 or 14 distortion coefficients, "
                                 f"got {getattr(self, name).size}")
        for name in ("K1", "K2", "D1", "D2", "R", "T"):
            if not np.all(np.isfinite(getattr(self, name))):
                raise ValueError(f"{where}: {name} holds NaN or inf")
        for name in ("K1", "K2"):
            k = getattr(self, name)
            if not (k[0, 0] > 0 and k[1, 1] > 0 and abs(k[2, 2] - 1) < 1e-6):
                raise ValueError(f"{where}: {name} is not an intrinsic matrix [fx 0 cx; 0 fy cy; 0 0 1]: {k.tolist()}")
        if not np.allclose(self.R @ self.R.T, np.eye(3), atol=1e-4) or np.linalg.det(self.R) < 0:
            raise ValueError(f"{where}: R is not a rotation matrix (R @ R.T != I or det(R) < 0)")
        if np.linalg.norm(self.T) == 0:
            raise ValueError(f"{where}: T is zero (the two cameras are at one place: no baseline)")
        if abs(self.T[0]) < max(abs(self.T[1]), abs(self.T[2])):
            raise ValueError(f"{where}: T = {self.T.tolist()} is not mostly horizontal; only left-right rigs are "
                             "supported (a vertical rig: rotate both images by 90 degrees first)")
        if self.T[0] > 0:
            raise ValueError(f"{where}: T[0] = {self.T[0]:g} > 0, so the 'right' camera is on the left of the "
                             "'left' one; swap the two images (and cameras)")

    @property
    def baseline(self) -> float:
        """``|T|``, in the unit of ``T``."""
        return float(np.linalg.norm(self.T))

    def scaled(self, sx: float, sy: float | None = None) -> StereoRig:
        """The rig for images resized by ``sx`` (columns) and ``sy`` (rows, default ``sx``)."""
        sy = sx if sy is None else sy
        s = np.diag([sx, sy, 1.0])
        size = None if self.image_size is None else (int(round(self.image_size[0] * sx)), int(round(self.image_size[1] * sy)))
        return StereoRig(s @ self.K1, self.D1, s @ self.K2, self.D2, self.R, self.T, size, self.source, self.rectified,
                         self.doffs * sx)


def _file_text(path: Path) -> str:
    try:
        return path.read_text(errors="replace")
    except OSError as exc:
        raise ValueError(f"{path}: cannot read the calibration: {exc.strerror or exc}") from None


_OPENCV_KEYS = {"K1": ("K1", "M1", "cameraMatrix1", "camera_matrix_1", "left_camera_matrix"),
                "D1": ("D1", "distCoeffs1", "dist_coeffs_1", "left_distortion"),
                "K2": ("K2", "M2", "cameraMatrix2", "camera_matrix_2", "right_camera_matrix"),
                "D2": ("D2", "distCoeffs2", "dist_coeffs_2", "right_distortion"),
                "R": ("R",), "T": ("T",)}


def _node_matrix(node: Any, name: str, path: Path) -> np.ndarray:
    """A ``cv2.FileNode`` holding an ``!!opencv-matrix`` or a list of numbers, as float64."""
    mat = None
    if node.isMap():
        try:
            mat = node.mat()
        except cv2.error:
            mat = None
    elif node.isSeq():
        mat = np.array([node.at(i).real() for i in range(node.size())])
    if mat is None or np.asarray(mat).size == 0:
        raise ValueError(f"{path}: {name} is not a matrix (an !!opencv-matrix or a list of numbers)")
    return np.asarray(mat, dtype=np.float64)


def read_opencv_calibration(path: str | os.PathLike) -> StereoRig:
    """Read an OpenCV stereo calibration (YAML or XML written by ``cv2.FileStorage``, e.g. the output of
    OpenCV's ``stereo_calib`` sample): ``K1, D1, K2, D2, R, T`` (``M1``/``cameraMatrix1`` ... accepted),
    ``image_size`` or ``imageSize`` ``[width, height]`` when present. Distortion may be missing (none)."""
    path = Path(path)
    _file_text(path)  # a missing / unreadable file: our message, not OpenCV's
    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except cv2.error as exc:
        raise ValueError(f"{path}: not an OpenCV YAML/XML calibration ({str(exc).strip().splitlines()[-1]})") from None
    if not fs.isOpened():
        raise ValueError(f"{path}: not an OpenCV YAML/XML calibration (cv2.FileStorage cannot open it)")
    try:
        values: dict[str, np.ndarray] = {}
        for key, names in _OPENCV_KEYS.items():
            for name in names:
                node = fs.getNode(name)
                if not node.empty():
                    values[key] = _node_matrix(node, name, path)
                    break
        size = None
        for name in ("image_size", "imageSize", "image_width"):
            node = fs.getNode(name)
            if node.empty():
                continue
            if name == "image_width":
                size = (int(node.real()), int(fs.getNode("image_height").real()))
            else:
                seq = _node_matrix(node, name, path).reshape(-1)
                if seq.size != 2:
                    raise ValueError(f"{path}: {name} must be [width, height], got {seq.tolist()}")
                size = (int(seq[0]), int(seq[1]))
            break
    finally:
        fs.release()
    missing = [k for k in ("K1", "K2", "R", "T") if k not in values]
    if missing:
        raise ValueError(f"{path}: an OpenCV stereo calibration needs K1, K2, R and T; missing {', '.join(missing)}")
    return StereoRig(values["K1"], values.get("D1", np.zeros(5)), values["K2"], values.get("D2", np.zeros(5)),
                     values["R"], values["T"], size, str(path))


def write_opencv_calibration(path: str | os.PathLike, rig: StereoRig) -> Path:
    """Write ``rig`` as an OpenCV YAML (``.yaml``/``.yml``) or XML (``.xml``) file :func:`read_opencv_calibration` reads."""
    path = Path(path)
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    for name in ("K1", "D1", "K2", "D2", "R"):
        fs.write(name, getattr(rig, name))
    fs.write("T", rig.T.reshape(3, 1))
    if rig.image_size is not None:
        fs.write("image_size", np.array(rig.image_size, dtype=np.int32).reshape(1, 2))
    fs.release()
    return path


_KITTI_LINE = re.compile(r"^\s*([A-Za-z_0-9]+)\s*:\s*(.*)$")


def read_kitti_calibration(path: str | os.PathLike, left: str = "02", right: str = "03") -> StereoRig:
    """Read KITTI's ``calib_cam_to_cam.txt`` (raw data): the unrectified ``K_xx``, ``D_xx``, ``R_xx``,
    ``T_xx`` and ``S_xx`` of cameras ``left`` and ``right`` (default ``02``/``03``, the colour pair).

    ``R_xx``/``T_xx`` map camera 00's frame to camera xx's, so the rig's ``R = R_right @ R_left.T`` and
    ``T = T_right - R @ T_left`` (metres)."""
    path = Path(path)
    values: dict[str, np.ndarray] = {}
    for line in _file_text(path).splitlines():
        match = _KITTI_LINE.match(line)
        if not match or match.group(1) == "calib_time":
            continue
        try:
            values[match.group(1)] = np.array(match.group(2).split(), dtype=np.float64)
        except ValueError:
            raise ValueError(f"{path}: {match.group(1)} must hold numbers, got {match.group(2).strip()!r}") from None
    need = {f"{k}_{c}": n for c in (left, right) for k, n in (("K", 9), ("D", 5), ("R", 9), ("T", 3))}
    missing = [k for k in need if k not in values]
    if missing:
        raise ValueError(f"{path}: not a KITTI calib_cam_to_cam.txt for cameras {left}/{right} "
                         f"(missing {', '.join(missing)})")
    for key, n in need.items():
        if values[key].size != n:
            raise ValueError(f"{path}: {key} must hold {n} numbers, got {values[key].size}")
    r_left, r_right = values[f"R_{left}"].reshape(3, 3), values[f"R_{right}"].reshape(3, 3)
    r = r_right @ r_left.T
    t = values[f"T_{right}"] - r @ values[f"T_{left}"]
    size = values.get(f"S_{left}")
    return StereoRig(values[f"K_{left}"].reshape(3, 3), values[f"D_{left}"], values[f"K_{right}"].reshape(3, 3),
                     values[f"D_{right}"], r, t, None if size is None or size.size != 2 else (int(size[0]), int(size[1])),
                     str(path))


def _middlebury_rig(path: Path) -> StereoRig:
    calib = read_middlebury_calib(path)
    k = np.array([[calib.fx, 0, calib.cx], [0, calib.fy, calib.cy], [0, 0, 1]])
    k2 = k.copy()
    k2[0, 2] += calib.doffs
    size = None if calib.width is None or calib.height is None else (calib.width, calib.height)
    return StereoRig(k, np.zeros(5), k2, np.zeros(5), np.eye(3), np.array([-calib.baseline, 0.0, 0.0]), size, str(path),
                     rectified=True, doffs=calib.doffs)


def load_calibration(calibration: str | os.PathLike | StereoRig) -> StereoRig:
    """A :class:`StereoRig` from a file of any supported format (told apart by content: ``cam0=`` is
    Middlebury, ``K_02:`` KITTI, anything else is tried as OpenCV YAML/XML), or the rig itself."""
    if isinstance(calibration, StereoRig):
        return calibration
    if not isinstance(calibration, (str, os.PathLike)):
        raise TypeError(f"a calibration is a file path or a StereoRig, got {type(calibration).__name__}")
    path = Path(calibration)
    if not path.is_file():
        raise ValueError(f"{path}: calibration file does not exist")
    text = _file_text(path)
    if re.search(r"^\s*cam0\s*=", text, re.M):
        return _middlebury_rig(path)
    if re.search(r"^\s*K_0\d\s*:", text, re.M):
        return read_kitti_calibration(path)
    if path.suffix.lower() in (".yaml", ".yml", ".xml", ".json") or text.lstrip().startswith(("%YAML", "<?xml", "<opencv")):
        return read_opencv_calibration(path)
    raise ValueError(f"{path}: not a calibration this package reads (OpenCV YAML/XML with K1, D1, K2, D2, R, T; KITTI "
                     "calib_cam_to_cam.txt; Middlebury calib.txt)")


# ============================================================================================
# Rectification
# ============================================================================================
@dataclass
class RectifiedPair:
    """A rectified pair and what it takes to use it.

    Attributes:
        left, right: ``uint8 [H, W, 3]`` RGB rectified views.
        calibration: the rectified left camera's intrinsics and the baseline (a
            :class:`~sg_stereo.inference.pointcloud.StereoCalibration`; depth ``= fx * baseline / (d + doffs)``),
            or ``None`` for an uncalibrated rectification (no metric scale).
        H1, H2: ``[3, 3]`` homographies from the original to the rectified views' pixels (exact without lens
            distortion; for a distorted calibration they hold for the undistorted image).
        method: ``"calibration"``, ``"identity"`` (an already rectified calibration) or ``"auto"``.
        matches: feature matches used (``"auto"``), else 0.
    """

    left: np.ndarray
    right: np.ndarray
    calibration: StereoCalibration | None
    H1: np.ndarray
    H2: np.ndarray
    method: str
    matches: int = 0
    extra: dict[str, Any] = field(default_factory=dict, repr=False)


def _load_rgb_uint8(image: Any, what: str) -> np.ndarray:
    from .inference.images import load_image
    from .inference.visualize import _as_rgb_uint8 as to_uint8

    return to_uint8(load_image(image, what))  # float32 [3, H, W] in 0..255, checked -> uint8 [H, W, 3]


def _check_pair(left: Any, right: Any) -> tuple[np.ndarray, np.ndarray]:
    lt, rt = _load_rgb_uint8(left, "left"), _load_rgb_uint8(right, "right")
    if lt.shape != rt.shape:
        raise ValueError(f"left and right images differ in size: {lt.shape[1]}x{lt.shape[0]} and {rt.shape[1]}x{rt.shape[0]}")
    return lt, rt


def rectify_pair(left: Any, right: Any, calibration: str | os.PathLike | StereoRig, alpha: float = 0.0) -> RectifiedPair:
    """Rectify one pair with a calibration (see the module docstring).

    Args:
        left, right: the raw images (anything :func:`~sg_stereo.inference.load_image` takes).
        calibration: a :class:`StereoRig` or a calibration file (:func:`load_calibration`). When its
            ``image_size`` differs from the images' size by one factor, the intrinsics are scaled to the images.
        alpha: ``cv2.stereoRectify``'s free scaling: 0 (default) keeps only valid pixels (no black borders),
            1 keeps every source pixel.
    """
    rig = load_calibration(calibration)
    lt, rt = _check_pair(left, right)
    h, w = lt.shape[:2]
    if rig.image_size is not None and tuple(rig.image_size) != (w, h):
        cw, ch = rig.image_size
        sx, sy = w / cw, h / ch
        if abs(sx - sy) > 0.01 * max(sx, sy):
            raise ValueError(f"{rig.source}: calibrated for {cw}x{ch} images, but the images are {w}x{h} (another "
                             "aspect ratio: crop or resize them as the calibration images were)")
        rig = rig.scaled(sx, sy)
    if rig.rectified:
        k = rig.K1
        calib = StereoCalibration(float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2]), rig.baseline,
                                  rig.doffs, w, h)
        return RectifiedPair(lt, rt, calib, np.eye(3), np.eye(3), "identity")
    r1, r2, p1, p2, q, _, _ = cv2.stereoRectify(rig.K1, rig.D1, rig.K2, rig.D2, (w, h), rig.R, rig.T.reshape(3, 1),
                                                flags=cv2.CALIB_ZERO_DISPARITY, alpha=float(alpha))
    views = []
    for k, d, r, p, image in ((rig.K1, rig.D1, r1, p1, lt), (rig.K2, rig.D2, r2, p2, rt)):
        mx, my = cv2.initUndistortRectifyMap(k, d, r, p, (w, h), cv2.CV_32FC1)
        views.append(cv2.remap(image, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT))
    baseline = float(-p2[0, 3] / p2[0, 0])
    if not baseline > 0:
        raise ValueError(f"{rig.source}: rectification gave a non-positive baseline ({baseline:g}); check the sign of T")
    calib = StereoCalibration(float(p1[0, 0]), float(p1[1, 1]), float(p1[0, 2]), float(p1[1, 2]), baseline,
                              float(p2[0, 2] - p1[0, 2]), w, h)
    h1 = p1[:, :3] @ r1 @ np.linalg.inv(rig.K1)
    h2 = p2[:, :3] @ r2 @ np.linalg.inv(rig.K2)
    return RectifiedPair(views[0], views[1], calib, h1, h2, "calibration", extra={"R1": r1, "R2": r2, "P1": p1, "P2": p2, "Q": q})


def match_features(left: np.ndarray, right: np.ndarray, ratio: float = 0.75, max_features: int = 4000
                   ) -> tuple[np.ndarray, np.ndarray]:
    """SIFT keypoints of two ``uint8`` images matched with Lowe's ratio test, mutually best: ``(pts_left,
    pts_right)``, ``float32 [N, 2]`` as ``(x, y)``."""
    sift = cv2.SIFT_create(nfeatures=max_features)
    grey = [cv2.cvtColor(im, cv2.COLOR_RGB2GRAY) if im.ndim == 3 else im for im in (left, right)]
    (k1, d1), (k2, d2) = (sift.detectAndCompute(g, None) for g in grey)
    if d1 is None or d2 is None or len(k1) < 2 or len(k2) < 2:
        return np.zeros((0, 2), np.float32), np.zeros((0, 2), np.float32)
    matcher = cv2.BFMatcher(cv2.NORM_L2)
    forward = matcher.knnMatch(d1, d2, k=2)
    backward = {m.queryIdx: m.trainIdx for m in matcher.match(d2, d1)}
    keep = [m[0] for m in forward if len(m) == 2 and m[0].distance < ratio * m[1].distance
            and backward.get(m[0].trainIdx) == m[0].queryIdx]
    pl = np.float32([k1[m.queryIdx].pt for m in keep]).reshape(-1, 2)
    pr = np.float32([k2[m.trainIdx].pt for m in keep]).reshape(-1, 2)
    return pl, pr


def _inliers(pl: np.ndarray, pr: np.ndarray, threshold: float = 1.0) -> tuple[np.ndarray | None, np.ndarray]:
    if len(pl) < 8:
        return None, np.zeros(len(pl), bool)
    f, mask = cv2.findFundamentalMat(pl, pr, cv2.FM_RANSAC, threshold, 0.999)
    if f is None or f.shape != (3, 3):
        return None, np.zeros(len(pl), bool)
    return f, mask.reshape(-1).astype(bool)


def vertical_offset(left: Any, right: Any) -> tuple[float, int]:
    """``(median |y_left - y_right|, matches)`` over SIFT matches that agree with one epipolar geometry
    (a fundamental matrix by RANSAC): how far the pair is from rectified, in pixels."""
    lt, rt = _check_pair(left, right)
    pl, pr = match_features(lt, rt)
    _, mask = _inliers(pl, pr, 2.0)
    if mask.sum() < 8:
        raise ValueError(f"too few feature matches to measure the vertical offset ({int(mask.sum())} found)")
    return float(np.median(np.abs(pl[mask, 1] - pr[mask, 1]))), int(mask.sum())


def _warp_points(hm: np.ndarray, pts: np.ndarray) -> np.ndarray:
    return cv2.perspectiveTransform(np.asarray(pts, np.float64).reshape(-1, 1, 2), hm).reshape(-1, 2)


def _rotation_homographies(params: np.ndarray, w: int, h: int) -> tuple[np.ndarray, np.ndarray]:
    """``(H1, H2) = (K R1 K^-1, K R2 K^-1)``: ``K`` of focal length ``w * exp(params[5])`` and principal point
    at the centre, ``R1`` a rotation of the left camera about y and z (``params[0:2]``; its x rotation is the
    gauge both cameras share), ``R2`` any rotation of the right one (``params[2:5]``, a rotation vector)."""
    f = w * float(np.exp(params[5]))
    k = np.array([[f, 0, w / 2], [0, f, h / 2], [0, 0, 1.0]])
    k_inv = np.linalg.inv(k)
    r1 = cv2.Rodrigues(np.array([0.0, params[0], params[1]]))[0]
    r2 = cv2.Rodrigues(np.asarray(params[2:5], dtype=np.float64))[0]
    return k @ r1 @ k_inv, k @ r2 @ k_inv


def _row_residuals(params: np.ndarray, pl: np.ndarray, pr: np.ndarray, w: int, h: int) -> np.ndarray:
    h1, h2 = _rotation_homographies(params, w, h)
    rows = _warp_points(h1, pl)[:, 1] - _warp_points(h2, pr)[:, 1]
    # a weak prior on the focal length (it is barely observable when the rotations are small)
    return np.concatenate([rows, [0.1 * np.sqrt(len(pl)) * params[5]]])


def _fit_rotations(pl: np.ndarray, pr: np.ndarray, w: int, h: int, iterations: int = 60) -> np.ndarray:
    """Levenberg-Marquardt with Huber weights (1 px) on the matches' row differences after rectification."""
    params, damping = np.zeros(6), 1e-3
    r = _row_residuals(params, pl, pr, w, h)
    cost = float(r @ r)
    for _ in range(iterations):
        jac = np.stack([(_row_residuals(params + e, pl, pr, w, h) - r) / 1e-6 for e in np.eye(6) * 1e-6], axis=1)
        weights = np.ones_like(r)
        weights[:-1] = 1.0 / np.maximum(np.abs(r[:-1]), 1.0)
        a = jac.T @ (jac * weights[:, None])
        step = np.linalg.solve(a + damping * np.diag(np.diag(a) + 1e-9), -(jac.T @ (weights * r)))
        trial = _row_residuals(params + step, pl, pr, w, h)
        if float(trial @ trial) < cost:
            params, r, cost, damping = params + step, trial, float(trial @ trial), damping / 3
            if np.abs(step).max() < 1e-9:
                break
        else:
            damping *= 5
    return params


def _border_free_zoom(h1: np.ndarray, h2: np.ndarray, w: int, h: int, largest: float = 1.5) -> np.ndarray:
    """The smallest zoom about the image centre (at most ``largest``) after which every output pixel of both
    warped views comes from inside its source image (no black borders; ``alpha=0`` of ``cv2.stereoRectify``).
    The warped images are convex, so checking the frame's corners suffices."""
    corners = np.float64([[0, 0], [w - 1, 0], [w - 1, h - 1], [0, h - 1]])

    def zoom(s: float) -> np.ndarray:
        return np.array([[s, 0, (1 - s) * (w - 1) / 2], [0, s, (1 - s) * (h - 1) / 2], [0, 0, 1.0]])

    def covered(s: float) -> bool:
        for hm in (h1, h2):
            src = _warp_points(np.linalg.inv(zoom(s) @ hm), corners)
            if np.any(src < -0.5) or np.any(src[:, 0] > w - 0.5) or np.any(src[:, 1] > h - 0.5):
                return False
        return True

    if covered(1.0):
        return np.eye(3)
    if not covered(largest):
        return zoom(largest)
    lo, hi = 1.0, largest
    for _ in range(30):
        mid = (lo + hi) / 2
        lo, hi = (lo, mid) if covered(mid) else (mid, hi)
    return zoom(hi)


def rectify_uncalibrated(left: Any, right: Any, min_matches: int = MIN_MATCHES) -> RectifiedPair:
    """Rectify one pair without a calibration (see the module docstring).

    SIFT matches, RANSAC on a fundamental matrix to drop wrong ones, then the quasi-Euclidean model of
    Fusiello & Irsara (2008): the views are turned by two camera rotations (and one shared focal length,
    the principal point at the centre) chosen so that matched features land in the same row. Unlike
    ``cv2.stereoRectifyUncalibrated`` (Hartley's projective method, whose disparities are centred on 0 and
    sheared), this keeps the disparities of a nearly rectified rig close to the true ones. The views are
    then zoomed about their centre just enough that no black border is left. Raises
    ``ValueError`` when fewer than ``min_matches`` matches agree with one epipolar geometry."""
    lt, rt = _check_pair(left, right)
    h, w = lt.shape[:2]
    pl, pr = match_features(lt, rt)
    f, mask = _inliers(pl, pr)
    found = int(mask.sum())
    if f is None or found < min_matches:
        raise ValueError(f"rectify='auto': too few feature matches ({found} consistent matches of {len(pl)} found, "
                         f"{min_matches} needed); the images may not overlap, lack texture or be too small -- "
                         "give a calibration file instead")
    pl, pr = pl[mask].astype(np.float64), pr[mask].astype(np.float64)
    params = _fit_rotations(pl, pr, w, h)
    h1, h2 = _rotation_homographies(params, w, h)
    if np.median(_warp_points(h1, pl)[:, 0] - _warp_points(h2, pr)[:, 0]) < 0:
        raise ValueError("rectify='auto': the matched features have negative disparities: the images look swapped "
                         "(the left image must be the left camera's)")
    zoom = _border_free_zoom(h1, h2, w, h)
    h1, h2 = zoom @ h1, zoom @ h2
    views = [cv2.warpPerspective(im, hm, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
             for im, hm in ((lt, h1), (rt, h2))]
    rows = np.abs(_warp_points(h1, pl)[:, 1] - _warp_points(h2, pr)[:, 1])
    return RectifiedPair(views[0], views[1], None, h1, h2, "auto", matches=found,
                         extra={"focal_length": w * float(np.exp(params[5])), "median_row_residual": float(np.median(rows))})


def map_disparity(disparity: np.ndarray, h_left: np.ndarray, h_right: np.ndarray,
                  valid: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Carry a left-view disparity map through a warp of the two views by homographies.

    A left pixel ``q`` with disparity ``d`` matches the right pixel ``q - (d, 0)``; after the views are warped
    by ``h_left`` and ``h_right`` (``cv2.warpPerspective`` convention: source to destination pixels) the
    match is ``h_left q`` and ``h_right (q - (d, 0))``. For every pixel ``p`` of the warped left view this
    returns the new disparity (x difference) and the row difference of the match (0 when the warped pair
    is rectified), NaN where ``p`` comes from outside the image or from an invalid pixel (``valid`` False;
    the source disparity is taken at the nearest pixel, so edges do not mix). Use it to carry ground truth
    into a rectified frame, or to measure how well a pair is rectified without features.

    Returns:
        ``(disparity, row_offset)``, ``float32 [H, W]`` each.
    """
    d = np.asarray(disparity, dtype=np.float64)
    h, w = d.shape
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float64)
    src = _warp_points(np.linalg.inv(h_left), np.stack([xs.ravel(), ys.ravel()], axis=1))
    col, row = np.rint(src[:, 0]).astype(np.int64), np.rint(src[:, 1]).astype(np.int64)
    inside = (col >= 0) & (col < w) & (row >= 0) & (row < h)
    d_src = np.full(h * w, np.nan)
    d_src[inside] = d[row[inside], col[inside]]
    if valid is not None:
        ok = np.zeros(h * w, bool)
        ok[inside] = np.asarray(valid, bool)[row[inside], col[inside]]
        d_src[~ok] = np.nan
    matched = _warp_points(h_right, np.stack([src[:, 0] - np.nan_to_num(d_src), src[:, 1]], axis=1))
    new = np.stack([xs.ravel(), ys.ravel()], axis=1) - matched
    new[~np.isfinite(d_src)] = np.nan
    return new[:, 0].reshape(h, w).astype(np.float32), new[:, 1].reshape(h, w).astype(np.float32)


def rectify(left: Any, right: Any, calibration: str | os.PathLike | StereoRig) -> RectifiedPair:
    """:func:`rectify_uncalibrated` for ``calibration="auto"``, else :func:`rectify_pair`."""
    if isinstance(calibration, str) and calibration == "auto":
        return rectify_uncalibrated(left, right)
    return rectify_pair(left, right, calibration)
