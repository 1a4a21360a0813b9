"""The training clock leaves out the time the process was stopped (SIGSTOP), which ``perf_counter`` counts."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from sg_stereo.training.run_logging import ActiveClock, LossWindow

REPO = Path(__file__).resolve().parents[1]

_CHILD = """
import sys, time
from sg_stereo.training.run_logging import ActiveClock
clock = ActiveClock(tick=0.1, gap=1.0)
active0, wall0 = clock(), time.perf_counter()
print("ready", flush=True)
sys.stdin.readline()
time.sleep(0.3)  # the clock's thread has woken since the process was continued
print(clock() - active0, time.perf_counter() - wall0, clock.stopped_seconds, flush=True)
clock.close()
"""


def _run_child(stop_for: float) -> tuple[float, float, float]:
    """(active, wall, stopped) seconds of a child process stopped for ``stop_for`` seconds (0: left running)."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}
    child = subprocess.Popen([sys.executable, "-c", _CHILD], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                             text=True, env=env)
    try:
        assert child.stdout.readline().strip() == "ready"
        if stop_for:
            child.send_signal(signal.SIGSTOP)
            time.sleep(stop_for)
            child.send_signal(signal.SIGCONT)
        else:
            time.sleep(4.0)
        out, _ = child.communicate("go\n", timeout=60)
    finally:
        if child.poll() is None:
            child.kill()
    active, wall, stopped = (float(x) for x in out.split())
    return active, wall, stopped


@pytest.mark.skipif(not hasattr(signal, "SIGSTOP"), reason="needs POSIX job-control signals")
def test_stopped_time_is_left_out():
    active, wall, stopped = _run_child(stop_for=4.0)
    assert wall > 4.0  # perf_counter ran through the stop
    assert stopped > 2.5  # all of it but at most the 1 s gap
    assert active == pytest.approx(wall - stopped, abs=0.05)
    assert active < 2.0


@pytest.mark.skipif(not hasattr(signal, "SIGSTOP"), reason="needs POSIX job-control signals")
def test_a_process_that_runs_is_not_counted_stopped():
    active, wall, stopped = _run_child(stop_for=0)
    assert stopped == 0.0
    assert active == pytest.approx(wall, abs=0.05)


class _Timers:
    """A wall clock and a CPU clock that a test moves by hand."""

    def __init__(self):
        self.wall, self.cpu = 1000.0, 10.0

    def advance(self, wall: float, cpu: float) -> None:
        self.wall += wall
        self.cpu += cpu


def _clock(timers: _Timers) -> ActiveClock:
    return ActiveClock(tick=0.5, gap=5.0, timer=lambda: timers.wall, cpu_timer=lambda: timers.cpu, start=False)


def test_a_stop_is_counted_past_the_gap_and_the_clock_never_runs_backwards():
    timers = _Timers()
    clock = _clock(timers)
    readings = [clock()]
    for _ in range(4):  # running: the watcher wakes on time, the process uses CPU
        timers.advance(0.5, 1.0)
        clock.tick()
        readings.append(clock())
    timers.advance(0.5, 0.0)  # then stopped for 60 s: read in small steps before the watcher wakes
    for _ in range(120):
        timers.advance(0.5, 0.0)
        readings.append(clock())
    clock.tick()
    readings.append(clock())
    assert all(b >= a for a, b in zip(readings, readings[1:]))
    assert clock.stopped_seconds == pytest.approx(60.5 - 5.0)
    assert readings[-1] - readings[0] == pytest.approx(2.0 + 5.0)


def test_a_late_wake_while_the_process_works_is_not_a_stop():
    timers = _Timers()
    clock = _clock(timers)
    timers.advance(20.0, 19.0)  # e.g. the main thread kept the GIL for 20 s: late, but busy
    clock.tick()
    assert clock.stopped_seconds == 0.0 and clock() == pytest.approx(1020.0)


def test_clock_settings_are_checked():
    with pytest.raises(ValueError, match="tick < gap"):
        ActiveClock(tick=1.0, gap=0.5)


def test_close_twice_is_fine():
    clock = ActiveClock(tick=0.05, gap=1.0)
    clock.close()
    clock.close()


class _FakeClock:
    def __init__(self):
        self.now = 100.0

    def __call__(self):
        return self.now


def test_loss_window_times_on_its_clock():
    clock = _FakeClock()
    window = LossWindow(torch.device("cpu"), clock=clock)
    window.add(torch.tensor(2.0), pairs=4)
    window.add(torch.tensor(4.0), pairs=4)
    clock.now += 10.0
    window.pause(2.0)  # e.g. a checkpoint: not training
    assert window.elapsed() == pytest.approx(8.0)

    class _Acc:
        def reduce(self, x, reduction):
            return x

    loss, seconds, rate = window.close(_Acc())
    assert loss == pytest.approx(3.0) and seconds == pytest.approx(8.0) and rate == pytest.approx(1.0)
    assert window.elapsed() == 0.0 and window.batches == 0
