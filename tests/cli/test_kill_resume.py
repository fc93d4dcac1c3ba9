"""Crash safety with real process kills: gs3lam-run is SIGKILLed at random moments (while
starting, tracking, mapping, checkpointing or writing its results), resumed with --resume,
and the finished run must equal an uninterrupted one byte for byte (CPU, one thread).

GS3LAM_KILL_POINTS sets how many kills (default 4: two fresh runs, each killed, its resume
killed again, then resumed to the end); the delays are seeded (GS3LAM_KILL_SEED): uniform
over the working time of an uninterrupted run, counted from the run's "gs3lam: N frames"
log line, or (3 in 10 of the second kills) uniform over its start-up.
"""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

import gs3lam
from gs3lam.io.checkpoint import CHECKPOINT_NAME, PREVIOUS_NAME, load_checkpoint

# The children import gs3lam from where this process found it (the installed package in CI,
# the checkout in development), and run outside the checkout so that `-m` cannot pick up an
# unbuilt source tree from the working directory.
PKG_PARENT = Path(gs3lam.__file__).resolve().parents[1]
ENV = {**os.environ, "OMP_NUM_THREADS": "1",
       "PYTHONPATH": os.pathsep.join(filter(None, [str(PKG_PARENT),
                                                   os.environ.get("PYTHONPATH")]))}  # fmt: skip
KILL_POINTS = int(os.environ.get("GS3LAM_KILL_POINTS", "4"))
SEED = int(os.environ.get("GS3LAM_KILL_SEED", "7"))
TINY = ["--device", "cpu", "--no-progress", "data.last_frame=9", "data.resize=[64,48]",
        "mapping.first_frame_iterations=20", "tracking.iterations=5", "mapping.iterations=5",
        "mapping.keyframe_every=2", "run.checkpoint_every=1", "run.deterministic=true",
        "eval.every=3"]  # fmt: skip
RESULTS = ("traj_est.tum", "traj_gt.tum", "map.ply", "map_semantic.npz", "map_semcolor.ply")


def command(out: Path) -> list[str]:
    base = [sys.executable, "-m", "gs3lam.cli.run"]
    if (out / "config.yaml").is_file():
        return [*base, "--resume", str(out), "--no-progress"]
    return [*base, "--config", "demo", "--output", str(out), *TINY]


def start(out: Path, log: Path) -> subprocess.Popen:
    with open(log, "ab") as f:
        return subprocess.Popen(command(out), cwd=out.parent, env=ENV, stdout=f, stderr=f)


def progress(out: Path) -> str:
    ckpt = out / "checkpoint"
    if not (ckpt / CHECKPOINT_NAME).exists() and not (ckpt / PREVIOUS_NAME).exists():
        return "no checkpoint"
    return f"next_frame {load_checkpoint(ckpt)['next_frame']}"


STARTED = "gs3lam: 10 frames"  # logged once the data is open and the work begins


def wait_started(proc: subprocess.Popen, log: Path, count: int, timeout: float = 120) -> float:
    """Seconds until the log holds `count` STARTED lines (or the process ended)."""
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < timeout and proc.poll() is None:
        if log.exists() and log.read_text(errors="replace").count(STARTED) >= count:
            break
        time.sleep(0.02)
    return time.perf_counter() - t0


@pytest.fixture(scope="module")
def straight(tmp_path_factory) -> tuple[Path, float, float]:
    """(output folder, start-up seconds, working seconds) of an uninterrupted run."""
    out = tmp_path_factory.mktemp("straight") / "run"
    log = out.parent / "log.txt"
    t0 = time.perf_counter()
    proc = start(out, log)
    startup = wait_started(proc, log, 1)
    assert proc.wait(timeout=300) == 0, log.read_text()
    return out, startup, time.perf_counter() - t0 - startup


def progress_of(out: Path) -> tuple:
    done = (out / "traj_est.tum").exists()
    return progress(out), "results written" if done else "no results yet"


def test_kill_9_at_random_points_then_resume_gives_the_same_run(straight, tmp_path):
    """Each experiment starts a fresh run, SIGKILLs it at a random moment of a run's
    duration, SIGKILLs the resumed run at another, then resumes to the end and compares."""
    ref, startup, work = straight
    rng = random.Random(SEED)
    events = []
    for e in range(max(1, (KILL_POINTS + 1) // 2)):
        out, log = tmp_path / f"run{e}", tmp_path / f"log{e}.txt"
        started = 0
        for k in range(2 if 2 * e + 1 < KILL_POINTS else 1):
            before = progress_of(out)
            proc = start(out, log)
            if k == 1 and rng.random() < 0.3:  # in the start-up: imports, opening the data
                phase, delay = "start-up", rng.uniform(0.05, startup)
            else:  # from the moment the work starts
                started += 1
                wait_started(proc, log, started)
                phase, delay = "work", rng.uniform(0.0, work)
            try:
                rc = proc.wait(timeout=delay)  # finished before its kill: resume anyway
                events.append(f"run {e} kill {k} {phase} +{delay:.2f}s: finished first (rc {rc})")
                continue
            except subprocess.TimeoutExpired:
                proc.send_signal(signal.SIGKILL)
                proc.wait(timeout=60)
                events.append(f"run {e} kill {k} {phase} +{delay:.2f}s: killed, "
                              f"{before} -> {progress_of(out)}")  # fmt: skip
            if log.read_text(errors="replace").count(STARTED) > started:
                started += 1  # a start-up kill that came after the start
        proc = start(out, log)
        assert proc.wait(timeout=300) == 0, log.read_text()[-3000:]
        check_same_run(ref, out, events)
    print("\n".join(events))


def check_same_run(ref: Path, out: Path, events: list[str]) -> None:
    for name in RESULTS:
        assert (ref / name).read_bytes() == (out / name).read_bytes(), (name, events)
    a, b = load_checkpoint(ref / "checkpoint"), load_checkpoint(out / "checkpoint")
    assert a["next_frame"] == b["next_frame"] == 10
    assert all(torch.equal(p, q) for p, q in zip(a["poses"], b["poses"])), events
    for name, value in a["field"].items():
        assert torch.equal(value, b["field"][name]), (name, events)


WRITER = """
import sys, torch
from gs3lam.io.checkpoint import save_checkpoint
folder = sys.argv[1]
print("ready", flush=True)
for i in range(10**6):
    save_checkpoint(folder, {"version": 1, "i": i, "payload": torch.full((200_000,), float(i))})
    print(i, flush=True)
"""


@pytest.mark.parametrize("delay", [0.0, 0.013, 0.05, 0.11, 0.23, 0.37])
def test_a_checkpoint_killed_mid_write_leaves_a_whole_one(tmp_path, delay):
    """A child rewrites a 0.8 MB checkpoint in a loop and is SIGKILLed `delay` s after its
    start-up: the folder always yields a complete checkpoint, the newest or the one before."""
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(tmp_path)], env=ENV,
                            cwd=tmp_path, stdout=subprocess.PIPE, text=True)  # fmt: skip
    assert proc.stdout.readline().strip() == "ready"
    time.sleep(delay)
    proc.send_signal(signal.SIGKILL)
    written = [int(line) for line in proc.communicate(timeout=60)[0].split()]
    last = written[-1] if written else -1
    if not (tmp_path / CHECKPOINT_NAME).exists() and not (tmp_path / PREVIOUS_NAME).exists():
        assert last == -1  # killed during the first write: nothing was promised yet
        return
    state = load_checkpoint(tmp_path)
    # The last reported write, or one more that finished before the kill, or (killed between
    # the two renames) the one before.
    assert last - 1 <= state["i"] <= last + 1
    assert torch.equal(state["payload"], torch.full((200_000,), float(state["i"])))
