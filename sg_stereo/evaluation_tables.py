"""Plain-text tables of :func:`sg_stereo.evaluation.evaluate`'s result (what ``sg-stereo evaluate`` prints).

* :func:`format_summary`: ``result["summary"]``, one row per mask (and its pooled values);
* :func:`format_by_range`: ``result["by_range"]``, one row per mask and ground-truth range;
* :func:`format_confidence`: ``result["confidence"]`` (AUSE, the sparsification curves) and ``result["multimodality"]``.

Each takes the result dict and returns the text; a missing or empty part gives a one-line note.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from .metrics import METRIC_NAMES, RANGE_NAMES

__all__ = ["format_by_range", "format_confidence", "format_summary"]


def format_summary(result: dict[str, Any], pooled: bool = True) -> str:
    """A plain-text table of ``result["summary"]``: one row per mask (and its pooled values)."""
    header = ["mask", "images", "EPE", "D1 %", ">1px %", ">2px %", ">3px %"]
    rows = []
    for key, s in result.get("summary", {}).items():
        def fmt(v: Any, digits: int) -> str:
            return "-" if v is None else f"{v:.{digits}f}"

        rows.append([key, str(s["images"])] + [fmt(s[m], 3 if m == "epe" else 2) for m in METRIC_NAMES])
        if pooled:
            rows.append([f"{key} (pooled)", ""] + [fmt(s.get(f"{m}_pooled"), 3 if m == "epe" else 2) for m in METRIC_NAMES])
    title = f"{result.get('model')} on {result.get('dataset') or 'dataset'}: {result.get('images')} pairs, {result.get('seconds_per_image', 0):.3f} s/pair"
    if not rows:
        return title + "\n(no ground truth: nothing scored)"
    return _table(title, header, rows)


def _table(title: str, header: list[str], rows: list[list[str]]) -> str:
    widths = [max(len(r[i]) for r in [header] + rows) for i in range(len(header))]
    line = "  ".join(h.ljust(w) if i == 0 else h.rjust(w) for i, (h, w) in enumerate(zip(header, widths)))
    out = [title, line, "-" * len(line)]
    for r in rows:
        out.append("  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths))))
    return "\n".join(out)


def format_by_range(result: dict[str, Any], masks: Sequence[str] | None = ("all", "noc")) -> str:
    """A plain-text table of ``result["by_range"]`` (pooled metrics per ground-truth range), one row per
    mask and range; ``masks=None`` prints every mask."""
    by_range = result.get("by_range") or {}

    def fmt(v: Any, digits: int) -> str:
        return "-" if v is None else f"{v:.{digits}f}"

    def span(r: dict[str, Any]) -> str:
        lo, hi = r["range"]
        return f"[{'-inf' if lo is None else f'{lo:g}'}, {'inf' if hi is None else f'{hi:g}'})"

    rows = []
    for key, bins in by_range.items():
        if masks is not None and key not in masks:
            continue
        for name in RANGE_NAMES:
            r = bins[name]
            rows.append([f"{key} {name}", span(r), str(r["pixels"])] + [fmt(r[m], 3 if m == "epe" else 2) for m in METRIC_NAMES])
    title = f"errors by ground-truth range (model max_disp {result.get('by_range_model_max_disp', '?')}, pooled over pixels)"
    if not rows:
        return title + "\n(no ground truth: nothing scored)"
    return _table(title, ["mask range", "gt px", "pixels", "EPE", "D1 %", ">1px %", ">2px %", ">3px %"], rows)


def format_confidence(result: dict[str, Any]) -> str:
    """One block of text on ``result["confidence"]`` (AUSE, the curves at a few fractions) and
    ``result["multimodality"]``."""
    lines = []
    conf = result.get("confidence", False)
    if conf is None:
        lines.append("confidence: no pixel with ground truth and a finite uncertainty")
    elif conf:
        lines.append(f"confidence ({conf['mask']}, {conf['pixels']} pixels): AUSE {conf['ause']:.4f} px "
                     f"(normalised by EPE {conf['epe']:.3f}: {conf['ause_normalized']:.4f})")
        fr = np.asarray(conf["fractions"])
        rows = []
        for target in (0.0, 0.1, 0.25, 0.5, 0.75, 0.9):
            j = int(np.argmin(np.abs(fr - target)))
            rows.append([f"{fr[j]:.2f}", f"{conf['curve'][j]:.3f}", f"{conf['oracle'][j]:.3f}"])
        lines.append(_table("sparsification (mean EPE of the pixels kept after removing a fraction)",
                            ["removed", "model", "oracle"], rows))
    mm = result.get("multimodality")
    if mm:
        mean = "-" if mm["mean"] is None else f"{mm['mean']:.4f}"
        lines.append(f"multimodality ({mm['mask']}, {mm['pixels']} pixels): mean mass outside +-1 bin of the mode {mean}")
    return "\n".join(lines)
