"""Run logs: ``output_dir/logs/train_log.jsonl`` (always) and TensorBoard (when importable and wanted)."""

from __future__ import annotations

import json
import logging
import math
import time
from pathlib import Path
from typing import Any, Optional

logger = logging.getLogger("sg_stereo.training")


def setup_logging(is_main: bool) -> None:
    if not logging.getLogger().handlers:
        logging.basicConfig(format="%(asctime)s %(levelname)s %(name)s: %(message)s", level=logging.INFO)
    logger.setLevel(logging.INFO if is_main else logging.WARNING)
    for name in ("accelerate.accelerator", "accelerate.checkpointing"):  # one line per saved file otherwise
        logging.getLogger(name).setLevel(logging.WARNING)


class RunLogger:
    """JSON lines (always) and TensorBoard (when importable and wanted), main process only.

    A resumed run keeps the records up to its checkpoint's step (``keep_until_step``) and drops the rest."""

    def __init__(self, log_dir: Path, enabled: bool, report_to: str, keep_until_step: Optional[int]) -> None:
        self.enabled = enabled
        self.path = log_dir / "train_log.jsonl"
        self.tb = None
        if not enabled:
            return
        log_dir.mkdir(parents=True, exist_ok=True)
        kept = []
        if keep_until_step is not None and self.path.is_file():
            for line in self.path.read_text().splitlines():
                try:
                    rec = json.loads(line)
                except json.JSONDecodeError:
                    continue
                if rec.get("step", 0) <= keep_until_step:
                    kept.append(line)
        self.path.write_text("".join(line + "\n" for line in kept))
        if report_to in ("auto", "tensorboard"):
            try:
                from torch.utils.tensorboard import SummaryWriter

                self.tb = SummaryWriter(str(log_dir / "tensorboard"))
            except Exception:  # tensorboard not installed: JSON lines only
                if report_to == "tensorboard":
                    logger.warning("report_to=tensorboard but tensorboard is not installed; logging to %s only", self.path)

    def log(self, record: dict[str, Any]) -> None:
        if not self.enabled:
            return
        record = {"time": round(time.time(), 3), **record}
        with open(self.path, "a") as f:
            f.write(json.dumps(record) + "\n")
        if self.tb is not None:
            step = int(record.get("step", 0))
            for k, v in record.items():
                if k not in ("step", "time", "epoch") and isinstance(v, (int, float)) and math.isfinite(v):
                    self.tb.add_scalar(k, v, step)
            self.tb.flush()

    def close(self) -> None:
        if self.tb is not None:
            self.tb.close()


class LossWindow:
    """The training loss summed on the device between two logging steps (no host sync per step)."""

    def __init__(self, device) -> None:
        import torch

        self.total = torch.zeros((), device=device)
        self.batches, self.pairs = 0, 0
        self.t0 = time.perf_counter()

    def add(self, loss, pairs: int) -> None:
        self.total += loss.detach().float()
        self.batches += 1
        self.pairs += pairs

    def pause(self, seconds: float) -> None:
        """Leave ``seconds`` (checkpoints, evaluations) out of the pairs/s rate."""
        self.t0 += seconds

    def close(self, accelerator) -> tuple[float, float, float]:
        """``(mean loss over processes, seconds, pairs/s)`` of the window, then start a new one."""
        mean = accelerator.reduce(self.total / max(1, self.batches), reduction="mean").item()
        elapsed = time.perf_counter() - self.t0
        rate = self.pairs / max(elapsed, 1e-9)
        self.total.zero_()
        self.batches, self.pairs = 0, 0
        self.t0 = time.perf_counter()
        return mean, elapsed, rate
