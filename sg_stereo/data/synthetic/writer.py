"""Writing a synthetic dataset to disk in the SceneFlow (FlyingThings3D) layout, with worker processes.

Output layout (read unchanged by :func:`sg_stereo.data.loaders.load_sceneflow`)::

    out/FlyingThings3D/frames_finalpass/{TRAIN,TEST}/A/<seq>/{left,right}/<frame>.png
    out/FlyingThings3D/frames_cleanpass/...             (same images, hard-linked when possible)
    out/FlyingThings3D/disparity/{TRAIN,TEST}/A/<seq>/left/<frame>.pfm
    out/FlyingThings3D/disparity_occlusions/.../left/<frame>.png  (write_occlusion=True: 255 = occluded)
    out/synthetic_sceneflow.json                        (parameters and counts)
"""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Sequence, Union

import cv2
import numpy as np

from ..formats import write_image, write_pfm
from .render import render_pair
from .scenes import GENERATOR_VERSION, _check_options, _num_objects
from .textures import _photos

PathLike = Union[str, os.PathLike]


def _link_or_copy(src: Path, dst: Path) -> None:
    dst.parent.mkdir(parents=True, exist_ok=True)
    if dst.exists():
        dst.unlink()
    try:
        os.link(src, dst)
    except OSError:
        shutil.copyfile(src, dst)


@dataclass(frozen=True)
class _Settings:
    """What every pair of one dataset shares (picklable: it travels to the worker processes)."""

    root: Path  # the FlyingThings3D folder
    height: int
    width: int
    max_disp: float
    seed: int
    frames_per_sequence: int
    passes: tuple[str, ...]
    write_right_disparity: bool
    write_occlusion: bool
    options: dict  # render_pair's scene options: textures, photometric, num_objects, generator_version


@dataclass(frozen=True)
class _WriteJob:
    """One pair to render and write: pair ``index`` of split ``part`` (``TRAIN``/``TEST``, seed code 0/1)."""

    settings: _Settings
    part: str
    code: int
    index: int


def _write_job(job: _WriteJob) -> None:
    """Render and write one pair (runs in the generator's worker processes or in-process)."""
    s, i = job.settings, job.index
    ft, passes = s.root, s.passes
    pair = render_pair(s.height, s.width, s.max_disp, seed=[int(s.seed), job.code, i], **s.options)
    seq, frame = f"{i // s.frames_per_sequence:04d}", f"{i % s.frames_per_sequence:04d}"
    rel = Path(job.part) / "A" / seq
    first = ft / f"frames_{passes[0]}" / rel
    write_image(first / "left" / f"{frame}.png", pair.left)
    write_image(first / "right" / f"{frame}.png", pair.right)
    for other in passes[1:]:
        for side in ("left", "right"):
            _link_or_copy(first / side / f"{frame}.png", ft / f"frames_{other}" / rel / side / f"{frame}.png")
    write_pfm(ft / "disparity" / rel / "left" / f"{frame}.pfm", pair.disparity)
    if s.write_right_disparity:
        write_pfm(ft / "disparity" / rel / "right" / f"{frame}.pfm", pair.disparity_right)
    if s.write_occlusion:
        path = ft / "disparity_occlusions" / rel / "left" / f"{frame}.png"
        path.parent.mkdir(parents=True, exist_ok=True)
        if not cv2.imwrite(str(path), pair.occlusion.astype(np.uint8) * 255):
            raise OSError(f"could not write {path}")


def _worker_init() -> None:
    cv2.setNumThreads(1)  # one pair per process; no nested thread pools


def default_workers() -> int:
    """The CPUs this process may use (``os.cpu_count()`` where that is unknown)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def generate_synthetic_sceneflow(
    out_dir: PathLike,
    num_pairs: int,
    height: int = 256,
    width: int = 512,
    max_disp: float = 192,
    seed: int = 0,
    test_fraction: float = 0.1,
    num_test: Optional[int] = None,
    frames_per_sequence: int = 10,
    passes: Sequence[str] = ("finalpass", "cleanpass"),
    write_right_disparity: bool = False,
    overwrite: bool = False,
    progress: Optional[bool] = None,
    *,
    textures: str = "mixed",
    photometric: bool = True,
    num_objects: Union[None, int, Sequence[int]] = None,
    generator_version: str = GENERATOR_VERSION,
    write_occlusion: bool = False,
    workers: Optional[int] = None,
) -> dict:
    """Write a synthetic SceneFlow-layout dataset (FlyingThings3D ``TRAIN`` / ``TEST``, subset ``A``).

    Args:
        out_dir: output root; ``load_sceneflow(out_dir, "train" | "test")`` reads it.
        num_pairs: total number of pairs (train + test).
        height, width: image size.
        max_disp: disparity range (see :func:`render_pair`).
        seed: base seed. Pair ``i`` of split ``s`` uses ``SeedSequence([seed, s, i])``, so a pair does
            not depend on ``num_pairs`` nor on ``workers``; the same seed writes identical bytes.
        test_fraction: share of ``num_pairs`` written to ``TEST`` (at least one pair when > 0 and
            ``num_pairs >= 2``), unless ``num_test`` is given.
        num_test: explicit number of test pairs.
        frames_per_sequence: frames per ``<seq>`` folder (names ``0000``, ``0001``, ...).
        passes: which ``frames_<pass>`` folders to write; the first is written, the others are
            hard links (or copies) of the same files.
        write_right_disparity: also write ``disparity/.../right/<frame>.pfm``.
        overwrite: remove an existing ``out_dir/FlyingThings3D`` first (otherwise a non-empty one is
            an error, so that stale pairs never mix in).
        progress: show a tqdm progress bar (default: when more than 20 pairs).
        textures, photometric, num_objects, generator_version: scene options of :func:`render_pair`
            (all written to the metadata, so that sets of other options are told apart).
        write_occlusion: also write ``disparity_occlusions/.../left/<frame>.png`` (255 = occluded).
        workers: render in this many processes (default: the CPUs available; ``1``: in-process).

    Returns:
        ``{"root": str, "train": n_train, "test": n_test, ...parameters}`` (all but ``root`` also
        written to ``out_dir/synthetic_sceneflow.json``).
    """
    if num_pairs < 1:
        raise ValueError(f"num_pairs must be >= 1, got {num_pairs}")
    if not passes or any(p not in ("finalpass", "cleanpass") for p in passes):
        raise ValueError(f"passes must be a non-empty subset of ('finalpass', 'cleanpass'), got {passes}")
    version = str(generator_version)
    _check_options(textures, version)
    n_obj = _num_objects(num_objects, version)
    if workers is not None and int(workers) < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    if textures != "procedural":
        _photos()  # fail early without scikit-image; forked workers inherit the loaded photographs
    if num_test is None:
        num_test = int(round(num_pairs * test_fraction))
        if test_fraction > 0 and num_pairs >= 2:
            num_test = max(1, num_test)
    num_test = min(max(0, int(num_test)), num_pairs)
    num_train = num_pairs - num_test
    out = Path(out_dir)
    ft = out / "FlyingThings3D"
    if ft.exists() and any(ft.iterdir()):
        if not overwrite:
            raise FileExistsError(f"{ft} is not empty; pass overwrite=True to replace it")
        shutil.rmtree(ft)
    out.mkdir(parents=True, exist_ok=True)

    options = {"textures": textures, "photometric": bool(photometric), "num_objects": n_obj,
               "generator_version": version}
    settings = _Settings(root=ft, height=height, width=width, max_disp=max_disp, seed=seed,
                         frames_per_sequence=frames_per_sequence, passes=tuple(passes),
                         write_right_disparity=write_right_disparity, write_occlusion=write_occlusion, options=options)
    jobs = ([_WriteJob(settings, "TRAIN", 0, i) for i in range(num_train)]
            + [_WriteJob(settings, "TEST", 1, i) for i in range(num_test)])
    if progress is None:
        progress = len(jobs) > 20
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(jobs), desc="synthetic SceneFlow", unit="pair")
    n_workers = min(default_workers() if workers is None else int(workers), len(jobs))
    try:
        if n_workers <= 1:
            for job in jobs:
                _write_job(job)
                if bar is not None:
                    bar.update(1)
        else:
            import multiprocessing as mp

            # fork: workers start at once and share the loaded photographs; spawn elsewhere
            ctx = mp.get_context("fork" if "fork" in mp.get_all_start_methods() else None)
            chunk = max(1, min(8, len(jobs) // (4 * n_workers)))
            with ctx.Pool(n_workers, initializer=_worker_init) as pool:
                for _ in pool.imap_unordered(_write_job, jobs, chunksize=chunk):
                    if bar is not None:
                        bar.update(1)
                pool.close()
                pool.join()
    finally:
        if bar is not None:
            bar.close()

    meta = {
        "train": num_train, "test": num_test, "height": height, "width": width,
        "max_disp": max_disp, "seed": seed, "frames_per_sequence": frames_per_sequence,
        "passes": list(passes), "generator": "sg_stereo.data.synthetic", "generator_version": version,
        "textures": textures, "photometric": bool(photometric), "num_objects": list(n_obj),
        "occlusion": bool(write_occlusion),
    }
    (out / "synthetic_sceneflow.json").write_text(json.dumps(meta, indent=2) + "\n")
    return {"root": str(out), **meta}
