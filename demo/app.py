"""sg_stereo in the browser: a Gradio app (the layout of a Hugging Face Space).

    pip install -e ".[demo]"        # gradio, scikit-image (the Motorcycle pair)
    python demo/app.py [--model DIR] [--port 7860] [--host 127.0.0.1]

Upload a rectified stereo pair (or keep the Motorcycle pair of Middlebury 2014, from scikit-image), give a
model directory (a ``save_pretrained`` folder or Hub id) and get the disparity (coloured), the uncertainty,
a 3D point cloud and downloads (PFM, 16-bit PNG, PLY). Without a trained model the app saves a small
randomly initialised MSNet2D to a temporary folder and says so: its output shows the pipeline, not the method.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

os.environ.setdefault("GRADIO_ANALYTICS_ENABLED", "False")

import numpy as np  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
if (REPO / "sg_stereo").is_dir() and str(REPO) not in sys.path:  # run from a checkout without installing
    sys.path.insert(0, str(REPO))

#: The trained model of the main job (`make train`), used by default when it exists.
TRAINED_MODEL = REPO / "outputs" / "sg-gwcnet-g-synthetic"
#: Middlebury 2014 Motorcycle, as scikit-image ships it (1/4 resolution): focal length (px), baseline (m).
MOTORCYCLE_FOCAL, MOTORCYCLE_BASELINE = 994.978, 0.193001
UNTRAINED_NOTE = "untrained: random weights (no trained model found), the output shows the pipeline only"

_predictors: dict[str, object] = {}


def motorcycle_pair() -> tuple[np.ndarray, np.ndarray]:
    """The default pair (``uint8 [500, 741, 3]`` each)."""
    from skimage.data import stereo_motorcycle

    left, right, _ = stereo_motorcycle()
    return left, right


def untrained_model_dir() -> str:
    """A small random-init MSNet2D saved once per process to a temporary folder."""
    path = Path(tempfile.gettempdir()) / f"sg_stereo_demo_untrained_{os.getpid()}"
    if not (path / "config.json").is_file():
        import torch

        from sg_stereo import SGConfig, SGStereoModel

        torch.manual_seed(0)
        SGStereoModel(SGConfig(backbone="msnet2d", max_disp=96)).save_pretrained(path)
        (path / "UNTRAINED").write_text(UNTRAINED_NOTE + "\n")
    return str(path)


def default_model() -> str:
    """The shipped default model (``pretrained/``, :func:`sg_stereo.pretrained.default_model_path`), else the
    main job's model, else a labelled untrained one (e.g. an install without ``pretrained/``)."""
    from sg_stereo.pretrained import default_model_path

    try:
        return default_model_path()
    except FileNotFoundError:
        return str(TRAINED_MODEL) if (TRAINED_MODEL / "config.json").is_file() else untrained_model_dir()


def model_label(model_dir: str) -> str:
    if (Path(model_dir) / "UNTRAINED").is_file():
        return f"**Model:** `{model_dir}` ({UNTRAINED_NOTE})"
    return f"**Model:** `{model_dir}`"


def get_predictor(model_dir: str):
    from sg_stereo import StereoPredictor

    if model_dir not in _predictors:
        _predictors[model_dir] = StereoPredictor(model_dir, device="cuda" if _cuda() else "cpu")
    return _predictors[model_dir]


def _cuda() -> bool:
    import torch

    return torch.cuda.is_available()


def point_cloud(disparity: np.ndarray, image: np.ndarray, focal: float, baseline: float, max_points: int = 60000):
    """The package's point cloud (:func:`sg_stereo.inference.pointcloud.disparity_to_point_cloud`; metres, x right,
    y down, z forward) of the pixels with a disparity above 0.5 px, subsampled to at most ``max_points``."""
    from sg_stereo.inference.pointcloud import PointCloud, disparity_to_point_cloud

    h, w = disparity.shape
    d = np.where(np.isfinite(disparity) & (disparity > 0.5), disparity, np.nan).astype(np.float32)
    cloud = disparity_to_point_cloud(d, focal, focal, w / 2, h / 2, baseline, image=image)
    step = max(1, int(np.ceil(len(cloud) / max_points)))
    return PointCloud(cloud.xyz[::step], None if cloud.rgb is None else cloud.rgb[::step])


def render_points(points: np.ndarray, colors: np.ndarray, size: tuple[int, int] = (360, 480), yaw: float = 35.0) -> np.ndarray:
    """A view of the point cloud from the side (rotated ``yaw`` degrees about the vertical axis), z-buffered."""
    h, w = size
    canvas = np.full((h, w, 3), 245, np.uint8)
    if len(points) == 0:
        return canvas
    centre = np.median(points, 0)
    a = np.deg2rad(yaw)
    rot = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]], np.float32)
    p = (points - centre) @ rot.T
    spread = np.percentile(np.abs(p[:, :2]), 98, axis=0) + 1e-6
    scale = 0.45 * min(w / spread[0], h / spread[1])
    u = np.round(w / 2 + p[:, 0] * scale).astype(int)
    v = np.round(h / 2 + p[:, 1] * scale).astype(int)
    inside = (u >= 0) & (u < w - 1) & (v >= 0) & (v < h - 1)
    u, v, depth, col = u[inside], v[inside], p[inside, 2], colors[inside]
    order = np.argsort(-depth)  # far first: near points overwrite them
    for du in (0, 1):
        for dv in (0, 1):
            canvas[v[order] + dv, u[order] + du] = col[order]
    return canvas


def run_pair(left, right, model_dir: str, scale: float):
    """The button: ``(disparity colour, uncertainty colour, point-cloud view, downloads, info)``."""
    import gradio as gr

    from sg_stereo.data import write_image, write_kitti_disparity, write_pfm
    from sg_stereo.inference import colorize

    if left is None or right is None:
        raise gr.Error("upload a left and a right image")
    left, right = np.asarray(left)[..., :3], np.asarray(right)[..., :3]
    if left.shape != right.shape:
        raise gr.Error(f"the images differ in size: {left.shape[1]}x{left.shape[0]} and {right.shape[1]}x{right.shape[0]}")
    model_dir = (model_dir or "").strip() or default_model()
    if not (Path(model_dir) / "config.json").is_file() and Path(model_dir).exists():
        raise gr.Error(f"{model_dir} is not a save_pretrained directory (no config.json)")
    if scale and scale != 1.0:
        import cv2

        size = (max(16, round(left.shape[1] * scale)), max(16, round(left.shape[0] * scale)))
        left, right = (cv2.resize(im, size, interpolation=cv2.INTER_AREA) for im in (left, right))
    try:
        predictor = get_predictor(model_dir)
    except Exception as error:  # noqa: BLE001  (shown in the page)
        raise gr.Error(f"cannot load the model {model_dir}: {error}") from None
    result = predictor.predict(left, right, value_range="0-255")
    focal = MOTORCYCLE_FOCAL * left.shape[1] / 741.0  # the Motorcycle calibration, scaled to this width
    cloud = point_cloud(result.disparity, left, focal, MOTORCYCLE_BASELINE)
    points, colors = cloud.xyz, cloud.rgb

    out = Path(tempfile.mkdtemp(prefix="sg_stereo_demo_"))
    files = [out / "disparity.pfm", out / "disparity.png", out / "disparity_color.png", out / "uncertainty.pfm",
             out / "points.ply"]
    write_pfm(files[0], result.disparity)
    write_kitti_disparity(files[1], result.disparity)
    write_image(files[2], result.colored)
    write_pfm(files[3], result.uncertainty)
    cloud.write_ply(files[4])
    d = result.disparity
    info = (f"{model_label(model_dir)}  \n{left.shape[1]}x{left.shape[0]} pixels; disparity {d.min():.1f} .. "
            f"{d.max():.1f} px (median {np.median(d):.1f}); mean uncertainty {result.uncertainty.mean():.2f} px; "
            f"{len(points):,} points (depth with the Motorcycle calibration, f = {focal:.0f} px, B = {MOTORCYCLE_BASELINE} m)")
    return (result.colored, colorize(result.uncertainty, colormap="magma"), render_points(points, colors),
            [str(f) for f in files], info)


def build_demo(model: str | None = None):
    import gradio as gr

    model = model or default_model()
    left, right = motorcycle_pair()
    with gr.Blocks(title="sg_stereo: stereo matching with Sampling-Gaussian supervision") as demo:
        gr.Markdown("# sg_stereo\nDeep stereo matching with Sampling-Gaussian supervision. Upload a rectified "
                    "pair (left, right) or keep the Middlebury Motorcycle pair, then press **Predict**.")
        with gr.Row():
            left_in = gr.Image(value=left, type="numpy", label="left image", elem_id="left")
            right_in = gr.Image(value=right, type="numpy", label="right image", elem_id="right")
        with gr.Row():
            model_in = gr.Textbox(value=model, label="model directory (save_pretrained folder or Hub id)", scale=3,
                                  elem_id="model")
            scale_in = gr.Slider(0.25, 1.0, value=0.5, step=0.05, label="image scale (smaller is faster)",
                                 elem_id="scale")
        status = gr.Markdown(model_label(model), elem_id="status")
        button = gr.Button("Predict", variant="primary", elem_id="predict")
        with gr.Row():
            disparity_out = gr.Image(type="numpy", label="disparity (turbo)", elem_id="disparity", format="png")
            uncertainty_out = gr.Image(type="numpy", label="uncertainty (magma)", elem_id="uncertainty", format="png")
            cloud_out = gr.Image(type="numpy", label="3D point cloud (side view)", elem_id="cloud", format="png")
        files_out = gr.File(label="downloads: disparity PFM / 16-bit PNG, uncertainty PFM, point cloud PLY",
                            file_count="multiple", elem_id="downloads")
        button.click(run_pair, [left_in, right_in, model_in, scale_in],
                     [disparity_out, uncertainty_out, cloud_out, files_out, status])
    return demo


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--model", default=None, help="model directory (default: the shipped model in pretrained/, else the main job's, else untrained)")
    parser.add_argument("--host", default=os.environ.get("GRADIO_SERVER_NAME", "127.0.0.1"))
    parser.add_argument("--port", type=int, default=int(os.environ.get("GRADIO_SERVER_PORT", 7860)))
    args = parser.parse_args(argv)
    build_demo(args.model).launch(server_name=args.host, server_port=args.port)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
