"""Helpers shared by the test modules: the reference networks' data, thread control, small pairs.

Import as ``from helpers import ...`` (pytest puts ``tests/`` on ``sys.path``). Everything a test reads
lives in the repository: ``tests/reference/`` holds the official key lists, BatchNorm statistics and
float64 outputs (see its README); the reference weights are re-drawn here from their recipe.
"""

from __future__ import annotations

import json
import math
import os
import zlib
from pathlib import Path

import torch

REPO_ROOT = Path(__file__).resolve().parents[1]
REFERENCE_DIR = REPO_ROOT / "tests" / "reference"
#: The fixtures as handed to the project (beside the checkout); only the test that checks this folder's
#: weight recipe against the original reads it, and it is optional (override with SG_STEREO_SHARED_REFERENCE).
SHARED_REFERENCE_DIR = Path(os.environ.get("SG_STEREO_SHARED_REFERENCE", REPO_ROOT.parent / "shared" / "reference"))

#: sg_stereo backbone name -> file stem under ``tests/reference``.
REFERENCE_NAMES = {"psmnet": "psmnet", "gwcnet-g": "gwcnet_g", "msnet2d": "msnet2d", "msnet3d": "msnet3d", "igev": "igev"}

#: Input size ``(H, W)`` of each float64 fixture (PSMNet's widest pooling branch needs 256 px).
FIXTURE64_SIZE = {"psmnet": (256, 512), "gwcnet-g": (64, 256), "msnet2d": (64, 256), "msnet3d": (64, 256), "igev": (64, 256)}


def _stem(name: str) -> str:
    return REFERENCE_NAMES.get(name, name)


# ------------------------------------------------------------------------------ reference weights


def reference_tensor(key: str, shape, dtype: str = "float32") -> torch.Tensor:
    """One tensor of the deterministic reference weights.

    Each key seeds its own generator with the CRC32 of its name, so the weights follow from the key list
    alone: integer tensors (``num_batches_tracked``) are zero; running variances ``0.5 + U[0, 1)``;
    running means ``0.1 N(0, 1)``; other vectors (biases, norm weights) ``base + 0.1 N(0, 1)`` with base 1
    for a ``weight`` and 0 otherwise; every other tensor ``N(0, 1) * sqrt(2 / fan_in)``.
    """
    shape = tuple(shape)
    if dtype.startswith("int") or key.endswith("num_batches_tracked"):
        return torch.zeros(shape, dtype=torch.long)
    generator = torch.Generator().manual_seed(zlib.crc32(key.encode()))
    if key.endswith("running_var"):
        return torch.rand(shape, generator=generator) + 0.5
    if key.endswith("running_mean"):
        return torch.randn(shape, generator=generator) * 0.1
    if len(shape) <= 1:
        return torch.randn(shape, generator=generator) * 0.1 + (1.0 if key.endswith("weight") else 0.0)
    return torch.randn(shape, generator=generator) * math.sqrt(2.0 / math.prod(shape[1:]))


def reference_keys(name: str) -> dict:
    """The official state-dict keys of ``name`` in order, each ``{"shape": [...], "dtype": ...}``."""
    with open(REFERENCE_DIR / f"{_stem(name)}.keys.json") as f:
        return json.load(f)


def reference_state_dict(name: str) -> dict[str, torch.Tensor]:
    """The official-named reference state dict of ``name`` (e.g. ``"psmnet"`` or ``"gwcnet_g"``): drawn
    tensors, with the shipped, calibrated BatchNorm running statistics."""
    from safetensors.torch import load_file

    state = {k: reference_tensor(k, v["shape"], v.get("dtype", "float32")) for k, v in reference_keys(name).items()}
    for key, value in load_file(str(REFERENCE_DIR / f"{_stem(name)}.bnstats.safetensors")).items():
        if key not in state or state[key].shape != value.shape:
            raise KeyError(f"{_stem(name)}.bnstats.safetensors: {key} does not match the key list")
        state[key] = value
    return state


# ------------------------------------------------------------------------------ float64 fixtures


def reference_inputs64(name: str) -> tuple[torch.Tensor, torch.Tensor]:
    """The float64 fixture's input pair: ``torch.manual_seed(0)``, two float32 draws, then ``.double()``
    (``randn`` for the ImageNet-normalised nets, ``rand * 255`` for IGEV)."""
    h, w = FIXTURE64_SIZE[name]
    torch.manual_seed(0)
    if name == "igev":
        left, right = torch.rand(1, 3, h, w) * 255, torch.rand(1, 3, h, w) * 255
    else:
        left, right = torch.randn(1, 3, h, w), torch.randn(1, 3, h, w)
    return left.double(), right.double()


def reference_fixture64(name: str) -> dict[str, torch.Tensor]:
    """The official networks' float64 outputs for ``name`` plus ``left`` / ``right`` (re-drawn, checked
    against the fingerprint stored with the outputs). Keys ``KEY.rows`` (PSMNet) give the rows of the
    full tensor that ``KEY`` keeps; see :func:`select_rows`."""
    from safetensors.torch import load_file

    fixture = load_file(str(REFERENCE_DIR / f"{_stem(name)}.fixture64.safetensors"))
    left, right = reference_inputs64(name)
    for side, image in (("left", left), ("right", right)):
        head = fixture.pop(f"{side}_head")
        if not torch.equal(image.flatten()[: head.numel()], head):
            raise AssertionError(
                f"the re-drawn {side} input of {name} differs from the fixture's (torch's seeded generator changed?)"
            )
        fixture[side] = image
    return fixture


def select_rows(ours: torch.Tensor, fixture: dict[str, torch.Tensor], key: str) -> torch.Tensor:
    """``ours`` reduced to the rows the fixture keeps for ``key`` (every row unless ``key.rows`` exists)."""
    rows = fixture.get(f"{key}.rows")
    return ours if rows is None else ours.index_select(-2, rows)


def max_abs_diff(ours: torch.Tensor, reference: torch.Tensor) -> float:
    """``max |ours - reference|`` after reshaping ``ours`` to the reference's shape (same element count)."""
    if ours.numel() != reference.numel():
        raise AssertionError(f"shape mismatch: {tuple(ours.shape)} vs {tuple(reference.shape)}")
    return (ours.reshape(reference.shape).to(reference.dtype) - reference).abs().max().item()


# ------------------------------------------------------------------------------ threads


from sg_stereo.threads import torch_threads  # noqa: E402,F401  (re-exported: ``from helpers import torch_threads``)


def run_main(main, argv) -> int:
    """A command's ``main(argv)`` in this process: its exit status (``SystemExit`` from argparse counts as
    one). Capture its output with ``capsys``; an escaping exception fails the test as a traceback would."""
    try:
        code = main(list(argv))
    except SystemExit as exit_:
        code = exit_.code
    return 0 if code is None else code if isinstance(code, int) else 2


def assert_metrics_close(ours, theirs, rel: float = 1e-6, where: str = "metrics") -> None:
    """Two (nested) metric dicts agree: the same keys, equal integers and strings, floats within ``rel``
    relative (``rel=0``: bit-equal). For results of one computation run in two processes or on two CPUs,
    whose float32 sums may differ in the last bits; a real difference (another mask, another padding) is
    far larger."""
    if isinstance(ours, dict) and isinstance(theirs, dict):
        assert ours.keys() == theirs.keys(), f"{where}: keys {sorted(ours)} != {sorted(theirs)}"
        for key in ours:
            assert_metrics_close(ours[key], theirs[key], rel, f"{where}[{key!r}]")
    elif isinstance(ours, (list, tuple)) and isinstance(theirs, (list, tuple)):
        assert len(ours) == len(theirs), f"{where}: lengths {len(ours)} != {len(theirs)}"
        for i, (a, b) in enumerate(zip(ours, theirs)):
            assert_metrics_close(a, b, rel, f"{where}[{i}]")
    elif isinstance(ours, float) or isinstance(theirs, float):
        assert isinstance(ours, (int, float)) and isinstance(theirs, (int, float)), f"{where}: {ours!r} != {theirs!r}"
        both_nan = math.isnan(ours) and math.isnan(theirs)  # e.g. a mask with no pixel on both sides
        assert both_nan or ours == theirs or math.isclose(ours, theirs, rel_tol=rel, abs_tol=0.0), (
            f"{where}: {ours!r} != {theirs!r} (relative tolerance {rel:g})")
    else:
        assert ours == theirs, f"{where}: {ours!r} != {theirs!r}"


def load_module(path: Path, name: str):
    """Import a script that is not a package module (``benchmarks/*.py``, ``demo/app.py``) by its path."""
    import importlib.util
    import sys

    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # dataclasses and pickling look the module up
    spec.loader.exec_module(module)
    return module


def warp_right_to_left(right, disp):
    """``right`` (``[H, W, 3]``) sampled at ``(x - disp, y)`` with linear interpolation along x: ``float32 [H, W, 3]``."""
    import numpy as np

    h, w = disp.shape
    xs = np.arange(w)[None, :] - disp
    x0 = np.clip(np.floor(xs).astype(np.int64), 0, w - 2)
    f = np.clip(xs - x0, 0.0, 1.0)[..., None]
    r = right.astype(np.float32)
    rows = np.arange(h)[:, None]
    return r[rows, x0] * (1 - f) + r[rows, x0 + 1] * f



def planted_predictor(planted: dict, config):
    """A :class:`~sg_stereo.StereoPredictor` that returns fixed results: the left image's top-left red value
    picks ``planted[value]``, a disparity ``[H, W]`` or a ``(disparity, uncertainty)`` pair (zero uncertainty
    for a disparity alone). ``config`` is what ``evaluate`` reads (``max_disp``, the backbone)."""
    import numpy as np

    from sg_stereo.inference import PredictionResult, StereoPredictor

    class PlantedPredictor(StereoPredictor):
        def __init__(self) -> None:  # no model: nothing to load
            self.batch_size = 1

        @property
        def config(self):
            return config

        def predict(self, left, right, batch_size=None, **options):
            out = []
            for image in left:
                value = planted[int(image[0, 0, 0])]
                d, u = value if isinstance(value, tuple) else (value, np.zeros_like(value))
                out.append(PredictionResult(d.astype(np.float32), u.astype(np.float32), np.zeros(d.shape + (3,), np.uint8)))
            return out

    return PlantedPredictor()


def write_small_synthetic_set(path: Path) -> Path:
    """Six 48x96 training pairs and two held-out ones up to 32 px (generator 2, final pass), for tiny runs."""
    from sg_stereo.data import generate_synthetic_sceneflow

    generate_synthetic_sceneflow(path, num_pairs=6, num_test=2, height=48, width=96, max_disp=32, seed=4,
                                 passes=("finalpass",), progress=False, workers=1)
    return path


def tiny_training_config(output_dir: Path, data_root: Path, **overrides):
    """A 2-step GwcNet-g run (range 32, 32x64 crops, one thread) on :func:`write_small_synthetic_set`'s pairs."""
    from sg_stereo.training import TrainingConfig

    values = dict(backbone="gwcnet-g", dataset="synthetic", data_root=str(data_root), max_disp=32, synthetic_max_disp=32,
                  crop_size=(32, 64), batch_size=2, max_steps=2, lr=1e-3, output_dir=str(output_dir),
                  checkpoint_every="0", logging_every=1, progress_bar=False, report_to="jsonl", num_workers=0, seed=7,
                  threads=1)
    values.update(overrides)
    return TrainingConfig(**values)
