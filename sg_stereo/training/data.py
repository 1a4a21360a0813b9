"""Training data: the dataset of a run, its reproducible augmentation and order, the synthetic set's cache.

The randomness of a training sample (crop, colour) is a pure function of ``(seed, epoch, sample index)``
and the order of an epoch a pure function of ``(seed, epoch)``, so a resumed run sees exactly the samples
and crops an uninterrupted run would have seen, whatever the number of workers or processes.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
from pathlib import Path
from typing import Any, Callable, Optional

import numpy as np
import torch

from ..evaluation import dataset_root
from .arguments import TrainingConfig

logger = logging.getLogger("sg_stereo.training")


class EpochShuffleSampler(torch.utils.data.Sampler):
    """A permutation of ``range(n)`` that depends only on ``(seed, epoch)`` (set with ``set_epoch``).

    It keeps no random state of its own, so a resumed run reproduces the order of every epoch.
    """

    def __init__(self, n: int, seed: int, shuffle: bool = True) -> None:
        self.n, self.seed, self.shuffle, self.epoch = int(n), int(seed), shuffle, 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return self.n

    def __iter__(self):
        if not self.shuffle:
            return iter(range(self.n))
        order = np.random.default_rng(np.random.SeedSequence([self.seed, self.epoch, 0x5EED])).permutation(self.n)
        return iter(order.tolist())


class StereoTrainingSet(torch.utils.data.Dataset):
    """Training samples: a decoded stereo dataset followed by a random ``StereoTransform``.

    The transform draws from ``np.random.default_rng(SeedSequence([seed, epoch, index]))``: the crop and
    colour of a sample depend only on the seed, the epoch (``set_epoch``) and the sample index.

    Items: ``left``/``right`` ``float32 [3, h, w]`` (normalised), ``disparity`` ``float32 [h, w]``,
    ``valid`` ``bool [h, w]`` (not for an unlabeled folder) and ``name``.
    """

    KEYS = ("left", "right", "disparity", "valid")

    def __init__(self, base, transform: Callable, seed: int) -> None:
        self.base, self.transform, self.seed, self.epoch = base, transform, int(seed), 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return len(self.base)

    def __getitem__(self, index: int) -> dict[str, Any]:
        index = int(index)
        sample = self.base[index]
        rng = np.random.default_rng(np.random.SeedSequence([self.seed, self.epoch, index]))
        out = self.transform(sample, rng=rng)
        item = {"name": str(sample.get("name", index))}
        item.update({k: out[k] for k in self.KEYS if k in out})  # an unlabeled set has no disparity / valid
        return item


def synthetic_root(cfg: TrainingConfig) -> Path:
    """Where the synthetic set of these settings lives (``data_root`` or a folder of the cache)."""
    if cfg.data_root:
        return Path(cfg.data_root)
    h, w = cfg.synthetic_size
    key = f"n{cfg.synthetic_pairs}-t{cfg.synthetic_test_pairs}-{h}x{w}-d{cfg.synthetic_max_disp}-s{cfg.synthetic_seed}"
    key += f"-{cfg.synthetic_textures}{'' if cfg.synthetic_photometric else '-clean'}-v{cfg.synthetic_generator}"
    return Path(cfg.synthetic_cache) / key


def ensure_synthetic(cfg: TrainingConfig, is_main: bool = True) -> Path:
    """Generate the synthetic SceneFlow-format set once (main process) and return its root.

    Without ``data_root`` the set lives in a cache folder named after its parameters and is reused when
    complete. An explicit ``data_root`` that already holds a set is used as it is (never overwritten)."""
    from ..data import generate_synthetic_sceneflow

    root = synthetic_root(cfg)
    meta_path = root / "synthetic_sceneflow.json"
    h, w = cfg.synthetic_size
    want = {"train": cfg.synthetic_pairs, "test": cfg.synthetic_test_pairs, "height": h, "width": w,
            "max_disp": cfg.synthetic_max_disp, "seed": cfg.synthetic_seed, "textures": cfg.synthetic_textures,
            "photometric": cfg.synthetic_photometric, "generator_version": cfg.synthetic_generator}
    if meta_path.is_file():
        meta = json.loads(meta_path.read_text())
        if cfg.data_root or all(meta.get(k) == v for k, v in want.items()):
            return root
        logger.warning("synthetic cache %s has other parameters (%s); regenerating it", root, meta)
    elif cfg.data_root and root.is_dir() and any(root.iterdir()):
        if (root / "FlyingThings3D").is_dir():
            return root  # a SceneFlow-layout folder without our metadata: use it as it is
        raise FileExistsError(f"data_root {root} is not empty and holds no synthetic set; choose another folder")
    if not is_main:
        return root
    logger.info("generating the synthetic SceneFlow set (%d + %d pairs, %dx%d) into %s",
                cfg.synthetic_pairs, cfg.synthetic_test_pairs, h, w, root)
    tmp = root.parent / f".{root.name}.tmp-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    generate_synthetic_sceneflow(tmp, num_pairs=cfg.synthetic_pairs + cfg.synthetic_test_pairs, height=h, width=w,
                                 max_disp=cfg.synthetic_max_disp, seed=cfg.synthetic_seed,
                                 num_test=cfg.synthetic_test_pairs, passes=("finalpass",), textures=cfg.synthetic_textures,
                                 photometric=cfg.synthetic_photometric, workers=cfg.synthetic_workers,
                                 generator_version=cfg.synthetic_generator,
                                 progress=cfg.progress_bar and None)
    if root.exists():
        shutil.rmtree(root)
    root.parent.mkdir(parents=True, exist_ok=True)
    os.replace(tmp, root)
    # The loaders read the folder back; the metadata keeps the folder's own path for reference.
    meta = json.loads(meta_path.read_text())
    meta["root"] = str(root)
    meta_path.write_text(json.dumps(meta, indent=2) + "\n")
    return root


def mixed_in_config(cfg: TrainingConfig) -> Optional[TrainingConfig]:
    """The settings of the second generated set ``synthetic_mix_*`` describes (``None`` without one): the
    first set's settings with the mix's pair count, size, range and generator, and as many held-out pairs
    (generated and kept apart, so that a set that equals an earlier recipe's keeps that recipe's split). It
    lives in ``synthetic_cache`` even when the first set is an explicit ``data_root``."""
    if not (cfg.dataset_spec.generated and cfg.synthetic_mix_pairs):
        return None
    return TrainingConfig.from_dict({**cfg.to_dict(), "data_root": None, "synthetic_pairs": cfg.synthetic_mix_pairs,
                                     "synthetic_size": list(cfg.synthetic_mix_size),
                                     "synthetic_max_disp": cfg.synthetic_mix_max_disp,
                                     "synthetic_generator": cfg.synthetic_mix_generator, "synthetic_mix_pairs": 0})


def data_root(cfg: TrainingConfig) -> Any:
    """The root the loaders read (the synthetic set's folder for ``synthetic``)."""
    return synthetic_root(cfg) if cfg.dataset_spec.generated else dataset_root(cfg.dataset, cfg.data_root)


def loader_options(cfg: TrainingConfig, list_file: Optional[str]) -> dict[str, Any]:
    """Options of the SceneFlow-format loaders (the same for the training and the held-out split)."""
    if cfg.dataset_spec.layout != "sceneflow":
        return {}
    options: dict[str, Any] = {"pass_": "finalpass" if cfg.dataset_spec.generated else cfg.sceneflow_pass}
    if list_file:
        options["list_file"] = list_file
    return options


def training_transform(cfg: TrainingConfig, normalization: str):
    """The ``cfg.augment`` preset: ``crop`` (the PSMNet / GwcNet / MSNet protocol), ``color`` (crop plus
    colour jitter) or ``igev`` (IGEV-Stereo's augmentation)."""
    from ..data import ColorJitter, StereoTransform

    # folder: the loader knows whether the ground truth is sparse (PNG disparities or masks); None defers to it
    sparse = cfg.dataset_spec.sparse
    options = dict(crop_size=cfg.crop_size, normalize=normalization, sparse=sparse, seed=cfg.seed)
    if cfg.augment == "igev":
        return StereoTransform.igev(**options)
    if cfg.augment == "color":
        return StereoTransform(color=ColorJitter(), **options)
    return StereoTransform.crop_only(**options)


def training_set(cfg: TrainingConfig, normalization: str) -> StereoTrainingSet:
    """The augmented training split of ``cfg.dataset``."""
    from ..data import build_dataset, get_decoder

    base = build_dataset(cfg.dataset, data_root(cfg), cfg.train_split or "train", max_disp=cfg.resolved_max_disp,
                         **loader_options(cfg, cfg.list_file))
    mix = mixed_in_config(cfg)
    if mix is not None:  # the second generated set's training pairs after the first's (the sampler shuffles)
        import datasets

        extra = build_dataset(mix.dataset, data_root(mix), "train", max_disp=cfg.resolved_max_disp,
                              **loader_options(mix, None))
        base = datasets.concatenate_datasets([base, extra])
    transform = training_transform(cfg, normalization)
    if transform.sparse is None:  # folder: sparse if the loader found PNG disparities or validity masks
        transform = transform.with_sparse(get_decoder(base).sparse)
    return StereoTrainingSet(base, transform, cfg.seed)


def training_loader(cfg: TrainingConfig, dataset: StereoTrainingSet, pin_memory: bool) -> torch.utils.data.DataLoader:
    from ..data import collate, worker_init_fn

    return torch.utils.data.DataLoader(
        dataset, batch_size=cfg.batch_size, sampler=EpochShuffleSampler(len(dataset), cfg.seed), collate_fn=collate,
        drop_last=True, num_workers=cfg.num_workers, worker_init_fn=worker_init_fn if cfg.num_workers else None,
        persistent_workers=False, pin_memory=pin_memory,
    )
