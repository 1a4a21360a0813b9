"""Rebuild this folder from the reference fixtures shipped beside the checkout (``../shared/reference``).

    python tests/reference/build_from_shared.py [SHARED_REFERENCE_DIR]

Copies the official key lists and BatchNorm statistics as they are, and from each float64 fixture keeps
what the tests read: every output disparity, the final classifier's logits (eval and train), and the
first values of the two input images (the inputs themselves are re-drawn from their seed by
``tests/helpers.py``; the stored values let a test name a drift of the generator instead of failing
on a mismatch of outputs). PSMNet's fixture is the largest (256x512 inputs): its train-mode outputs and
logits keep the top and bottom bands of rows only, which still cover every image border.
"""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

import torch
from safetensors.torch import load_file, save_file

HERE = Path(__file__).resolve().parent
NAMES = ("psmnet", "gwcnet_g", "msnet2d", "msnet3d", "igev")
HEAD_VALUES = 16  # first values of each input image kept as a fingerprint of the seeded draw
BAND = 32  # PSMNet: rows kept at the top and at the bottom of full-resolution tensors (BAND / 4 at 1/4)


def band_rows(height: int, band: int) -> torch.Tensor:
    return torch.cat([torch.arange(band), torch.arange(height - band, height)])


def trim(name: str, fixture: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    out: dict[str, torch.Tensor] = {}
    classifier = "classifier" if name == "igev" else "classif3"
    for key, value in fixture.items():
        if key in ("left", "right"):
            out[f"{key}_head"] = value.flatten()[:HEAD_VALUES].clone()
        elif "_logits_" in key and not key.endswith(classifier):
            continue  # the other heads are checked through their disparities
        elif name == "psmnet" and key != "eval_out_0":
            height = value.shape[-2]
            rows = band_rows(height, BAND if "_out_" in key else BAND // 4)
            out[key] = value.index_select(-2, rows).contiguous()
            out[f"{key}.rows"] = rows
        else:
            out[key] = value.contiguous()
    return out


def main(shared: Path) -> None:
    for name in NAMES:
        shutil.copyfile(shared / f"{name}.keys.json", HERE / f"{name}.keys.json")
        shutil.copyfile(shared / f"{name}.bnstats.safetensors", HERE / f"{name}.bnstats.safetensors")
        fixture = load_file(str(shared / f"{name}.fixture64.safetensors"))
        save_file(trim(name, fixture), str(HERE / f"{name}.fixture64.safetensors"))
        print(f"{name}: {sum(1 for k in fixture)} tensors -> {HERE / (name + '.fixture64.safetensors')}")


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else HERE.parents[2] / "shared" / "reference")
