"""Dataset loaders: SceneFlow, KITTI 2012/2015, Middlebury and your own folders as :class:`datasets.Dataset`,
one module each (``sceneflow``, ``kitti``, ``middlebury``, ``folder``) over one decoder (``decoder``).

The Arrow table holds **file paths only** (one row per stereo pair, sorted, deterministic). Pixels
are decoded lazily by a :class:`StereoDecoder` installed with ``Dataset.with_transform``; indexing
a loaded dataset returns a *sample*::

    {
        "name":      str,                       # e.g. "FlyingThings3D/TRAIN/A/0000/0006", "000001_10"
        "left":      torch.uint8   [3, H, W],   # RGB
        "right":     torch.uint8   [3, H, W],
        "disparity": torch.float32 [H, W],      # left-view disparity in pixels; 0 where not finite
        "valid":     torch.bool    [H, W],      # ground truth usable (see each loader)
        "valid_noc": torch.bool    [H, W],      # KITTI (disp_noc) / Middlebury (mask0nocc) only
        "obj_map":   torch.uint8   [H, W],      # KITTI 2015 only: 0 = background, >0 = foreground
    }

Test splits without ground truth have no ``disparity`` / ``valid``. With a training or evaluation
transform attached (:func:`with_sample_transform`, or ``transform=`` on the loaders) the images
become normalised ``float32 [3, h, w]`` tensors instead (see :mod:`sg_stereo.data.transforms`).

Reading a column of a decoded dataset (``ds["name"]``) decodes every row, as ``datasets`` runs the
transform on all columns; read metadata from the raw table instead: ``ds.with_format(None)["name"]``.

Every problem with the tree (missing folder, unpaired file, size mismatch, empty split, unreadable
file) raises :class:`~sg_stereo.data.formats.StereoDataError` naming the path and what was expected.
"""

from .decoder import SampleTransform, StereoDecoder, get_decoder, with_sample_transform
from .folder import load_folder
from .kitti import KITTI2012_VAL_IDS, KITTI2015_VAL_IDS, load_kitti
from .middlebury import load_middlebury
from .sceneflow import SCENEFLOW_SUBSETS, load_sceneflow

__all__ = [
    "SampleTransform",
    "KITTI2015_VAL_IDS",
    "KITTI2012_VAL_IDS",
    "SCENEFLOW_SUBSETS",
    "StereoDecoder",
    "load_sceneflow",
    "load_kitti",
    "load_middlebury",
    "load_folder",
    "with_sample_transform",
    "get_decoder",
]

