"""Predict disparity maps with a trained sg_stereo model (``sg-stereo predict``, ``scripts/predict.py``).

One pair::

    sg-stereo predict left.png right.png --model outputs/msnet2d-sg -o predictions
    sg-stereo predict left.png right.png                 # the shipped default model

writes ``predictions/left_disp.pfm`` (float32 disparity), ``left_disp.png`` (KITTI 16-bit PNG,
``round(d * 256)``, 0 = invalid) and ``left_disp_color.png`` (coloured map); with ``--uncertainty``
also ``left_uncertainty.pfm`` and ``left_uncertainty_color.png``; with ``--focal`` and
``--baseline`` also ``left_depth.pfm`` (``focal * baseline / d``, inf where ``d <= 0``).

Your own camera: ``--rectify calib.yaml`` rectifies each pair first with a calibration (OpenCV YAML/XML
with ``K1, D1, K2, D2, R, T``; KITTI ``calib_cam_to_cam.txt``; Middlebury ``calib.txt``), ``--rectify auto``
from feature matches; the outputs are then in the rectified left view, and ``LEFT_rect_left.png`` /
``LEFT_rect_right.png`` show the rectified pair. From a calibration, ``--ply`` and depth take the
rectified focal length and baseline (the unit of ``T``) unless given. ``--lr-check`` runs the mirrored,
swapped pair too and keeps the pixels whose two disparities agree within ``--lr-threshold`` px: the
others are 0 in ``LEFT_disp.png`` (KITTI's invalid), ``inf`` in ``LEFT_disp.pfm`` (Middlebury's unknown)
and left out of the point cloud; ``LEFT_valid.png`` is the mask (255 kept, 0 rejected).

``--model`` may also be an ``.onnx`` file of ``sg-stereo export``: the network then runs in ONNX Runtime.

Point clouds: ``--ply`` writes ``left.ply`` (binary PLY, x y z in the unit of the baseline and the
left image's colours), from ``--calib calib.txt`` (Middlebury: cam0, doffs, baseline in mm, written in
metres) or ``--fx`` (or ``--focal``), ``--fy`` (default fx), ``--cx``/``--cy`` (default the image centre),
``--baseline`` and ``--doffs``; explicit flags override the file; ``--max-depth`` drops far points.

Folders of pairs: pass two directories; images are matched by file name (every left image needs a
right image of the same name), outputs are named after the left images, and a progress bar is shown.
A pair that cannot be predicted (an unreadable image, a right image of another size than its left
image) is skipped: the other pairs are written and a summary names the broken files at the end.

Exit status: 0 every pair was predicted; 1 some pair could not be predicted (the outputs of the
others are written, the broken files are listed on stderr); 2 an argument error (bad option, missing
file, folder or model directory, a model that cannot be loaded), reported as one ``error:`` line.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from ..pretrained import looks_like_hub_id
from .base import ArgumentParser, UsageError, command, prog

IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".ppm", ".pgm", ".tif", ".tiff", ".webp"}
#: The exit status when some pairs of a folder could not be predicted (the others are written).
EXIT_PAIRS_FAILED = 1




def parse_args(argv=None) -> argparse.Namespace:
    p = ArgumentParser(prog=prog("predict"), description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__.split("\n\n", 1)[1])
    p.add_argument("left", help="left image, or a folder of left images")
    p.add_argument("right", help="right image, or a folder of right images (same file names)")
    p.add_argument("--model", default=None, help="a save_pretrained directory (or Hub id) of an SGStereoModel, or an exported .onnx file "
                   "(default: the shipped model, pretrained/ in the repository, or $SG_STEREO_DEFAULT_MODEL)")
    p.add_argument("-o", "--output", default="predictions", help="output folder (default: ./predictions)")
    p.add_argument("--uncertainty", action="store_true", help="also write the uncertainty (std of the distribution, px)")
    p.add_argument("--focal", type=float, default=None, help="focal length in pixels (with --baseline: write depth)")
    p.add_argument("--baseline", type=float, default=None, help="stereo baseline (depth is in its unit)")
    p.add_argument("--device", default=None, help="cpu, cuda, cuda:1, ... (default: cuda if available)")
    p.add_argument("--dtype", default=None, choices=["float32", "float16", "bfloat16"], help="network dtype")
    p.add_argument("--batch-size", type=int, default=1, help="pairs per forward pass (same-size pairs only)")
    p.add_argument("--padding", default="replicate", choices=["replicate", "zeros"], help="padding mode")
    p.add_argument("--max-megapixels", type=float, default=None,
                   help="run big pairs in overlapping tiles of at most this many megapixels each (bounded memory; "
                        "e.g. 0.5 keeps GwcNet-g under about 2.5 GB at any image size)")
    p.add_argument("--input-scale", default="1",
                   help="resize both images by this factor before the network and bring the disparity back (default 1; "
                        "1.5 is more precise on the shipped model, at about 2x the time, for disparities up to about 139 px); "
                        "'auto': run the pair as it is and at 1.5, each pixel from the 1.5 pass where both put it within "
                        "its reach (the whole range kept, at about 3.5x the time)")
    p.add_argument("--colormap", default="turbo", help="colour map of the coloured disparity (turbo, magma, ...)")
    p.add_argument("--max-color", type=float, default=None, help="disparity mapped to the last colour (default: 99th percentile per image)")
    g = p.add_argument_group("your own camera")
    g.add_argument("--rectify", default=None, metavar="CALIB|auto",
                   help="rectify each pair first: a calibration file (OpenCV YAML/XML, KITTI calib_cam_to_cam.txt, "
                        "Middlebury calib.txt) or 'auto' (from feature matches)")
    g.add_argument("--lr-check", action="store_true",
                   help="left-right consistency check: mark pixels whose left and right disparities disagree as invalid "
                        "(twice the network time)")
    g.add_argument("--lr-threshold", type=float, default=None, help="largest accepted left-right difference, px (default 1)")
    g = p.add_argument_group("point clouds")
    g.add_argument("--ply", action="store_true", help="also write a coloured point cloud LEFT.ply")
    g.add_argument("--calib", default=None, help="a Middlebury calib.txt (cam0, doffs, baseline in mm)")
    for name, text in (("fx", "focal length in x, px (default --focal)"), ("fy", "focal length in y, px (default fx)"),
                       ("cx", "principal point column, px (default the image centre)"),
                       ("cy", "principal point row, px (default the image centre)")):
        g.add_argument(f"--{name}", type=float, default=None, help=text)
    g.add_argument("--doffs", type=float, default=None, help="x-difference of the principal points, px (Middlebury; default 0)")
    g.add_argument("--max-depth", type=float, default=None, help="drop points farther than this (unit of the baseline)")
    args = p.parse_args(argv)
    if args.lr_threshold is not None:
        if not args.lr_check:
            p.error("--lr-threshold needs --lr-check")
        if not (math.isfinite(args.lr_threshold) and args.lr_threshold > 0):
            p.error(f"--lr-threshold must be a positive number, got {args.lr_threshold:g}")
    args.rig = None
    if args.rectify is not None and args.rectify != "auto":
        from ..rectify import load_calibration

        try:
            args.rig = load_calibration(args.rectify)
        except (ValueError, TypeError) as exc:
            raise UsageError(f"--rectify {exc}") from None
    if not args.ply:
        for name in ("calib", "fx", "fy", "cx", "cy", "doffs", "max_depth"):
            if getattr(args, name) is not None:
                p.error(f"--{name.replace('_', '-')} needs --ply")
        if (args.focal is None) != (args.baseline is None):
            p.error("--focal and --baseline must be given together")
    for name in ("focal", "baseline", "max_color", "fx", "fy", "max_depth"):
        value = getattr(args, name)
        if value is not None and not (math.isfinite(value) and value > 0):
            p.error(f"--{name.replace('_', '-')} must be a positive number, got {value:g}")
    for name in ("cx", "cy", "doffs"):
        value = getattr(args, name)
        if value is not None and not math.isfinite(value):
            p.error(f"--{name} must be a finite number, got {value:g}")
    if args.batch_size < 1:
        p.error(f"--batch-size must be at least 1, got {args.batch_size}")
    args.camera = camera_parameters(args) if args.ply else None
    return args


def camera_parameters(args: argparse.Namespace) -> dict:
    """The point-cloud intrinsics of ``--ply``: ``--calib`` overridden by explicit flags (cx/cy may stay None)."""
    camera = {"fx": None, "fy": None, "cx": None, "cy": None, "baseline": None, "doffs": 0.0}
    if args.calib is not None:
        from ..inference.pointcloud import read_middlebury_calib

        try:
            calib = read_middlebury_calib(args.calib)
        except ValueError as exc:
            raise UsageError(f"--calib {exc}") from None
        camera.update(fx=calib.fx, fy=calib.fy, cx=calib.cx, cy=calib.cy, baseline=calib.baseline, doffs=calib.doffs)
    fx = args.fx if args.fx is not None else args.focal
    for name, value in (("fx", fx), ("fy", args.fy), ("cx", args.cx), ("cy", args.cy), ("baseline", args.baseline),
                        ("doffs", args.doffs)):
        if value is not None:
            camera[name] = value
    if camera["fy"] is None or args.fx is not None and args.fy is None and args.calib is None:
        camera["fy"] = camera["fx"]
    if camera["fx"] is None or camera["baseline"] is None:
        if getattr(args, "rig", None) is not None and all(v is None for v in (fx, args.baseline, args.fy, args.cx, args.cy)):
            camera = None  # the rectified calibration of each pair (PredictionResult.point_cloud)
        else:
            raise UsageError("--ply needs --calib, --rectify with a calibration file, or --fx (or --focal) and --baseline")
    try:
        import plyfile  # noqa: F401
    except ImportError:
        raise UsageError("--ply needs the plyfile package: pip install plyfile") from None
    return camera


def check_model(model: str) -> None:
    """A local ``save_pretrained`` directory or ``.onnx`` file, or a Hub id when no such directory exists."""
    path = Path(model)
    if path.suffix.lower() == ".onnx":
        if not path.is_file():
            raise UsageError(f"--model {model}: ONNX file does not exist")
        return
    if path.is_dir():
        if not (path / "config.json").is_file():
            raise UsageError(f"--model {model}: not a save_pretrained directory (it has no config.json)")
    elif path.exists():
        raise UsageError(f"--model {model}: not a directory")
    elif not looks_like_hub_id(model):  # "outputs/run" with ./outputs: a local path
        raise UsageError(f"--model {model}: directory does not exist")


def check_device(device: str | None) -> None:
    if device is None:
        return
    import torch

    try:
        dev = torch.device(device)
    except (RuntimeError, ValueError) as exc:
        raise UsageError(f"--device {device}: {exc}") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise UsageError(f"--device {device}: CUDA is not available on this machine")


def list_pairs(left: Path, right: Path) -> list[tuple[Path, Path]]:
    """``[(left, right)]``: one pair of files, or two folders matched by file name."""
    for p in (left, right):
        if not p.exists():
            raise UsageError(f"{p} does not exist")
    if left.is_dir() != right.is_dir():
        raise UsageError(f"LEFT and RIGHT must both be files or both be folders ({left}, {right})")
    if not left.is_dir():
        return [(left, right)]
    lefts = {p.name: p for p in sorted(left.iterdir()) if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES}
    rights = {p.name: p for p in sorted(right.iterdir()) if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES}
    if not lefts:
        raise UsageError(f"{left} contains no images ({', '.join(sorted(IMAGE_SUFFIXES))})")
    missing = sorted(set(lefts) - set(rights))
    if missing:
        raise UsageError(f"no right image for {len(missing)} left image(s), e.g. {right / missing[0]} (pairs are matched by file name)")
    extra = sorted(set(rights) - set(lefts))
    if extra:
        print(f"warning: ignoring {len(extra)} right image(s) without a left image, e.g. {right / extra[0]}", file=sys.stderr)
    return [(lefts[n], rights[n]) for n in sorted(lefts)]


def check_output(output: str) -> None:
    if Path(output).exists() and not Path(output).is_dir():
        raise UsageError(f"--output {output}: not a folder")


def output_folder(output: str) -> Path:
    out = Path(output)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError):
        raise UsageError(f"--output {output}: not a folder") from None
    except OSError as exc:
        raise UsageError(f"--output {output}: cannot create it: {exc.strerror or exc}") from None
    return out


def write_outputs(result, stem: str, out: Path, uncertainty: bool, colormap: str, camera: dict | None = None,
                  max_depth: float | None = None, ply: bool = False) -> list[Path]:
    from sg_stereo.data.formats import write_image, write_kitti_disparity, write_pfm
    from sg_stereo.inference import colorize

    import numpy as np

    written = [out / f"{stem}_disp.pfm", out / f"{stem}_disp.png", out / f"{stem}_disp_color.png"]
    disparity = result.disparity
    if result.valid is not None:
        disparity = np.where(result.valid, disparity, np.float32(np.inf))
    write_pfm(written[0], disparity)
    write_kitti_disparity(written[1], np.where(np.isfinite(disparity), disparity, 0))
    write_image(written[2], result.colored)
    if result.valid is not None:
        written.append(out / f"{stem}_valid.png")
        write_image(written[-1], result.valid.astype(np.uint8) * 255)
    if result.rectification is not None:
        written += [out / f"{stem}_rect_left.png", out / f"{stem}_rect_right.png"]
        write_image(written[-2], result.rectification.left)
        write_image(written[-1], result.rectification.right)
    if uncertainty:
        written += [out / f"{stem}_uncertainty.pfm", out / f"{stem}_uncertainty_color.png"]
        write_pfm(written[-2], result.uncertainty)
        write_image(written[-1], colorize(result.uncertainty, colormap="magma"))
    if result.depth is not None:
        written.append(out / f"{stem}_depth.pfm")
        write_pfm(written[-1], result.depth)
    if camera is None and ply:
        written.append(result.point_cloud(max_depth=max_depth).write_ply(out / f"{stem}.ply"))
    if camera is not None:
        h, w = result.size
        cx = (w - 1) / 2.0 if camera["cx"] is None else camera["cx"]
        cy = (h - 1) / 2.0 if camera["cy"] is None else camera["cy"]
        cloud = result.point_cloud(camera["fx"], camera["fy"], cx, cy, camera["baseline"], camera["doffs"], max_depth)
        written.append(cloud.write_ply(out / f"{stem}.ply"))
    return written


def load_predictor(args: argparse.Namespace):
    from sg_stereo.inference import COLORMAPS, StereoPredictor

    if args.colormap not in COLORMAPS:
        raise UsageError(f"--colormap must be one of {', '.join(sorted(COLORMAPS))}, got {args.colormap!r}")
    check_device(args.device)
    if args.max_megapixels is not None and not args.max_megapixels > 0:
        raise UsageError(f"--max-megapixels must be > 0, got {args.max_megapixels:g}")
    from sg_stereo.inference.predictor import parse_input_scale

    try:
        args.input_scale = parse_input_scale(str(args.input_scale))
    except ValueError as exc:
        raise UsageError(f"--input-scale: {exc}") from None
    if Path(args.model).suffix.lower() == ".onnx":
        if args.max_megapixels is not None:
            raise UsageError("--max-megapixels (tiled inference) needs a PyTorch model, not an .onnx file")
        if args.dtype not in (None, "float32"):
            raise UsageError(f"--dtype {args.dtype}: an ONNX model runs in float32")
        try:
            return StereoPredictor(args.model, device=args.device, batch_size=args.batch_size, padding_mode=args.padding,
                                   backend="onnxruntime", input_scale=args.input_scale)
        except (ImportError, ValueError, TypeError) as exc:
            raise UsageError(f"--model {args.model}: {str(exc).strip().splitlines()[0]}") from None
        except Exception as exc:  # noqa: BLE001  (onnxruntime's own errors on a broken file)
            raise UsageError(f"--model {args.model}: cannot load the ONNX model: {str(exc).strip().splitlines()[0]}") from None
    if not Path(args.model).is_dir():  # a Hub id: its retries would log warnings before our error line
        from huggingface_hub.utils import logging as hub_logging

        hub_logging.set_verbosity_error()
    try:
        return StereoPredictor(args.model, device=args.device, dtype=args.dtype, batch_size=args.batch_size, padding_mode=args.padding,
                               max_megapixels=args.max_megapixels, input_scale=args.input_scale)
    except Exception as exc:  # noqa: BLE001  (a broken directory, a Hub id that cannot be fetched: one line)
        reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        where = "" if Path(args.model).is_dir() else "directory does not exist and "
        raise UsageError(f"--model {args.model}: {where}cannot load the model: {reason}") from None


def predict_pairs(predictor, pairs, args, out: Path, folder: bool) -> list[tuple[Path, Path, str]]:
    """Predict and write every pair; returns ``(left, right, reason)`` of the pairs that failed."""
    from tqdm.auto import tqdm

    options = {
        "focal_length": args.focal if args.baseline is not None else None,  # depth: --focal and --baseline
        "baseline": args.baseline if args.focal is not None else None,
        "colormap": args.colormap,
        "color_range": None if args.max_color is None else (0.0, args.max_color),
        "rectify": getattr(args, "rig", None) or getattr(args, "rectify", None),
        "lr_check": bool(getattr(args, "lr_check", False)),
    }
    if getattr(args, "lr_threshold", None) is not None:
        options["lr_threshold"] = args.lr_threshold
    failed: list[tuple[Path, Path, str]] = []
    bar = tqdm(total=len(pairs), unit="pair", disable=not folder)
    for start in range(0, len(pairs), args.batch_size):
        chunk = pairs[start : start + args.batch_size]
        loaded = []
        for left, right in chunk:  # load first: a broken pair must not take its batch down
            try:
                loaded.append((left, right, *predictor.prepare_pair(str(left), str(right))))
            except (ValueError, TypeError) as exc:
                failed.append((left, right, str(exc)))
        try:
            groups = [loaded] if loaded else []
            results = [predictor.predict([p[2] for p in loaded], [p[3] for p in loaded], value_range="0-255", **options)] if loaded else []
        except ValueError:  # e.g. a fixed-size ONNX graph and a pair of another size: find it, keep the others
            groups, results = [], []
            for pair in loaded:
                try:
                    results.append(predictor.predict([pair[2]], [pair[3]], value_range="0-255", **options))
                    groups.append([pair])
                except ValueError as exc:
                    failed.append((pair[0], pair[1], str(exc)))
        for group, group_results in zip(groups, results):
            for (left, *_), result in zip(group, group_results):
                written = write_outputs(result, left.stem, out, args.uncertainty, args.colormap,
                                        getattr(args, "camera", None), args.max_depth, getattr(args, "ply", False))
                if not folder:
                    for path in written:
                        print(path)
        bar.update(len(chunk))
    bar.close()
    return failed


def run_predict(argv=None) -> int:
    """Run the command line; argument errors raise :class:`UsageError`."""
    args = parse_args(argv)
    pairs = list_pairs(Path(args.left), Path(args.right))
    if args.model is None:  # the shipped default model
        from sg_stereo.pretrained import default_model_path

        try:
            args.model = default_model_path()
        except FileNotFoundError as exc:
            raise UsageError(str(exc)) from None
    check_model(args.model)
    check_output(args.output)
    predictor = load_predictor(args)
    out = output_folder(args.output)  # made once the model is loaded: no empty folder after an error
    folder = len(pairs) > 1 or Path(args.left).is_dir()
    failed = predict_pairs(predictor, pairs, args, out, folder)
    done = len(pairs) - len(failed)
    if folder:
        print(f"wrote predictions of {done} pairs to {out}")
    if not failed:
        return 0
    print(f"error: {len(failed)} of {len(pairs)} pairs could not be predicted:", file=sys.stderr)
    for left, right, reason in failed:
        print(f"  {left} | {right}: {reason}", file=sys.stderr)
    return EXIT_PAIRS_FAILED


@command
def main(argv=None) -> int:
    """``sg-stereo predict``: :func:`run_predict`; a :class:`UsageError` becomes its one ``error:`` line on stderr
    and exit status 2."""
    return run_predict(argv)
