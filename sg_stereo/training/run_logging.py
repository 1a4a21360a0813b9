"""Run logs: ``output_dir/logs/train_log.jsonl`` (always) and TensorBoard (when importable and wanted)."""

from __future__ import annotations

import json
import logging
import math
import threading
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


class ActiveClock:
    """A monotonic clock (seconds) that leaves out the time the process was stopped (SIGSTOP, Ctrl-Z):
    ``time.perf_counter`` runs on through a stop, so a run paused while other work used the machine would
    count the pause as training.

    A daemon thread wakes every ``tick`` seconds. A wake more than ``gap`` seconds after the one before, over
    which the process used almost no CPU time (under a quarter of the interval: a process held up by its own
    work, e.g. a call that keeps the GIL, uses CPU meanwhile), means the process did not run: the interval's
    excess over ``gap`` is counted as stopped. So each stop is counted short by at most ``gap``. A late
    interval not yet seen by the thread is counted at once; the clock stands still over it and never runs
    backwards. Each process of a multi-process run has its own clock: a rank that waits in a collective for a
    stopped rank counts that wait as training.

    ``timer`` and ``cpu_timer`` (``time.perf_counter``, ``time.process_time``) and ``start=False`` (no thread;
    call :meth:`tick`) are for tests."""

    def __init__(self, tick: float = 0.5, gap: float = 5.0, timer=time.perf_counter, cpu_timer=time.process_time,
                 start: bool = True) -> None:
        if not 0 < tick < gap:
            raise ValueError(f"ActiveClock needs 0 < tick < gap, got tick={tick}, gap={gap}")
        self.tick_seconds, self.gap = tick, gap
        self._timer, self._cpu_timer = timer, cpu_timer
        self._stopped = 0.0
        self._lock = threading.Lock()
        self._last, self._last_cpu = timer(), cpu_timer()
        self._halt = threading.Event()
        self._thread = None
        if start:
            self._thread = threading.Thread(target=self._watch, name="sg_stereo-active-clock", daemon=True)
            self._thread.start()

    def _unseen(self, now: float, cpu: float) -> float:
        """Stopped seconds since the last wake (lock held)."""
        late = now - self._last
        if late <= self.gap or cpu - self._last_cpu >= 0.25 * late:
            return 0.0
        return late - self.gap

    def tick(self) -> None:
        """One wake of the watcher: count the interval since the last one, start the next."""
        with self._lock:
            now, cpu = self._timer(), self._cpu_timer()
            self._stopped += self._unseen(now, cpu)
            self._last, self._last_cpu = now, cpu

    def _watch(self) -> None:
        while not self._halt.wait(self.tick_seconds):
            self.tick()

    def __call__(self) -> float:
        with self._lock:
            now = self._timer()
            return now - self._stopped - self._unseen(now, self._cpu_timer())

    @property
    def stopped_seconds(self) -> float:
        """Seconds the process was stopped since the clock started."""
        with self._lock:
            return self._stopped + self._unseen(self._timer(), self._cpu_timer())

    def close(self) -> None:
        """Stop the watcher thread (safe to call more than once)."""
        self._halt.set()
        if self._thread is not None:
            self._thread.join()
            self._thread = None


class LossWindow:
    """The training loss summed on the device between two logging steps (no host sync per step), and the
    training time of the window on an :class:`ActiveClock` (time the process was stopped is not training)."""

    def __init__(self, device, clock: Optional[ActiveClock] = None) -> None:
        import torch

        self.clock = clock if clock is not None else ActiveClock()
        self.total = torch.zeros((), device=device)
        self.batches, self.pairs = 0, 0
        self.t0 = self.clock()

    def add(self, loss, pairs: int) -> None:
        self.total += loss.detach().float()
        self.batches += 1
        self.pairs += pairs

    def pause(self, seconds: float) -> None:
        """Leave ``seconds`` (checkpoints, evaluations) out of the pairs/s rate."""
        self.t0 += seconds

    def elapsed(self) -> float:
        """Training seconds since the window opened."""
        return self.clock() - self.t0

    def close(self, accelerator) -> tuple[float, float, float]:
        """``(mean loss over processes, seconds, pairs/s)`` of the window, then start a new one."""
        mean = accelerator.reduce(self.total / max(1, self.batches), reduction="mean").item()
        elapsed = self.elapsed()
        rate = self.pairs / max(elapsed, 1e-9)
        self.total.zero_()
        self.batches, self.pairs = 0, 0
        self.t0 = self.clock()
        return mean, elapsed, rate
