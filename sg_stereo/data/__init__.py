"""Stereo data: file formats, dataset loaders, transforms and a synthetic SceneFlow generator.

Quick start::

    from sg_stereo.data import generate_synthetic_sceneflow, build_dataset, StereoTransform, collate

    generate_synthetic_sceneflow("data/synth", num_pairs=100)
    ds = build_dataset("synthetic", "data/synth", "train", transform=StereoTransform(crop_size=(256, 512)))
    loader = torch.utils.data.DataLoader(ds, batch_size=4, shuffle=True, collate_fn=collate)

See :mod:`sg_stereo.data.loaders` for the sample layout.

Importing this package turns OpenCV's own thread pool off (``cv2.setNumThreads(0)``): the data
pipeline parallelises with DataLoader worker processes, and an OpenCV pool created in the main
process deadlocks forked workers that touch it.
"""

import cv2 as _cv2

_cv2.setNumThreads(0)

from .build import DATASET_NAMES, build_dataset
from .formats import (
    StereoDataError,
    image_size,
    read_image,
    read_kitti_disparity,
    read_kitti_obj_map,
    read_mask,
    read_middlebury_disparity,
    read_pfm,
    read_pfm_header,
    write_image,
    write_kitti_disparity,
    write_pfm,
)
from .loaders import (
    KITTI2012_VAL_IDS,
    KITTI2015_VAL_IDS,
    SCENEFLOW_SUBSETS,
    StereoDecoder,
    get_decoder,
    load_folder,
    load_kitti,
    load_middlebury,
    load_sceneflow,
    with_sample_transform,
)
from .synthetic import SyntheticPair, generate_synthetic_sceneflow, render_pair
from .transforms import (
    IMAGENET_MEAN,
    IMAGENET_STD,
    NORMALIZATION_MODES,
    ColorJitter,
    EvalTransform,
    StereoTransform,
    collate,
    denormalize,
    normalization_for_backbone,
    normalize,
    worker_init_fn,
)

__all__ = [
    "DATASET_NAMES", "build_dataset",
    "StereoDataError", "image_size", "read_image", "read_kitti_disparity", "read_kitti_obj_map",
    "read_mask", "read_middlebury_disparity", "read_pfm", "read_pfm_header", "write_image",
    "write_kitti_disparity", "write_pfm",
    "KITTI2012_VAL_IDS", "KITTI2015_VAL_IDS", "SCENEFLOW_SUBSETS", "StereoDecoder", "get_decoder",
    "load_folder", "load_kitti", "load_middlebury", "load_sceneflow", "with_sample_transform",
    "SyntheticPair", "generate_synthetic_sceneflow", "render_pair",
    "IMAGENET_MEAN", "IMAGENET_STD", "NORMALIZATION_MODES", "ColorJitter", "EvalTransform",
    "StereoTransform", "collate", "denormalize", "normalization_for_backbone", "normalize",
    "worker_init_fn",
]
