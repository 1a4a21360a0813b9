"""Inference: run a stereo model on image pairs.

:class:`StereoPredictor` (reusable) and :func:`predict` (one-off) take image pairs in any common form,
prepare them for the backbone, run the network and return a :class:`PredictionResult` per pair::

    from sg_stereo import predict
    result = predict("left.png", "right.png", model="outputs/msnet2d-sg")
    result.disparity    # float32 [H, W], pixels
    result.uncertainty  # float32 [H, W], std of the predicted distribution, pixels
    result.colored      # uint8 [H, W, 3] RGB visualisation

``left`` and ``right`` are each one image or a list of images (then a list of results is returned,
in order). The package is split by concern:

* :mod:`~sg_stereo.inference.images`: :func:`load_image` -- paths, PIL images, numpy arrays and
  tensors, their value ranges and the errors on bad input;
* :mod:`sg_stereo.image_processing`: :class:`StereoImageProcessor` -- normalisation for the backbone
  (``model.config.normalization``) and padding **at the top and on the right** to a multiple of
  ``model.config.input_multiple`` (and at least the model's minimum input size), ``"replicate"``
  (default) or ``"zeros"`` (the official PSMNet/GwcNet/MobileStereoNet KITTI test protocol); the
  outputs are cropped back to the input size;
* :mod:`~sg_stereo.inference.visualize`: :func:`colorize`, :func:`disparity_to_depth` and
  :class:`PredictionResult` (``depth = focal_length * baseline / disparity``, ``inf`` where
  ``disparity <= 0``);
* :mod:`~sg_stereo.inference.predictor`: :class:`StereoPredictor` and :func:`predict`
  (``backend="onnxruntime"`` runs a file of :func:`sg_stereo.export.to_onnx`, see
  :mod:`~sg_stereo.inference.onnx_backend`);
* :mod:`~sg_stereo.inference.pointcloud`: :meth:`PredictionResult.point_cloud`, PLY files
  (:func:`write_ply` / :func:`read_ply`) and Middlebury ``calib.txt`` (:func:`read_middlebury_calib`);
* ``sg-stereo predict`` (``scripts/predict.py``): :mod:`sg_stereo.commands.predict`.
"""

from ..image_processing import PADDING_MODES, StereoImageProcessor
from .images import VALUE_RANGES, ImageInput, is_batch, load_image, load_pair
from .pointcloud import PointCloud, StereoCalibration, read_middlebury_calib, read_ply, write_ply
from .predictor import BACKENDS, StereoPredictor, predict
from .visualize import (
    COLORMAPS,
    OutputOptions,
    PredictionResult,
    colorize,
    disparity_to_depth,
)

__all__ = [
    "BACKENDS",
    "COLORMAPS",
    "PADDING_MODES",
    "VALUE_RANGES",
    "ImageInput",
    "OutputOptions",
    "PointCloud",
    "PredictionResult",
    "StereoCalibration",
    "StereoImageProcessor",
    "StereoPredictor",
    "colorize",
    "disparity_to_depth",
    "is_batch",
    "load_image",
    "load_pair",
    "predict",
    "read_middlebury_calib",
    "read_ply",
    "write_ply",
]
