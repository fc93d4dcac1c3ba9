"""The tracking and mapping loops, guards included, read nothing back to the host per
iteration: on a GPU each such read would make the loop wait for the device.

On CPU there is nothing to wait for, so the reads are counted instead: every Tensor method
that hands a value to Python (item, tolist, float(), bool(), ...) and boolean-mask indexing,
when called from the SLAM loop's own modules (the rasterizer checks its CPU inputs on the
host; on CUDA it does not). The count must not grow with the number of iterations.
"""

from __future__ import annotations

import dataclasses
import sys

import pytest
import torch

import gs3lam.slam.field as field_module
import gs3lam.slam.finite as finite
import gs3lam.slam.losses as losses
import gs3lam.slam.mapping as mapping
import gs3lam.slam.render as render
import gs3lam.slam.tracking as tracking
from gs3lam.slam.field import SGField
from gs3lam.slam.mapping import map_frame
from gs3lam.slam.settings import mapping_settings, tracking_settings
from gs3lam.slam.tracking import track_frame

from .helpers import demo_config, demo_field, demo_scene, frame_tensors, perturb_pose

LOOP_FILES = {m.__file__ for m in (tracking, mapping, losses, render, finite, field_module)}
READS = ("item", "tolist", "cpu", "numpy", "__bool__", "__float__", "__int__", "__index__")


@pytest.fixture
def host_reads(monkeypatch):
    """A list that collects (method, file, line) of every host read from the loop's modules."""
    seen: list[tuple[str, str, int]] = []

    def counting(name, original):
        def wrapped(self, *args, **kwargs):
            caller = sys._getframe(1)
            if caller.f_code.co_filename in LOOP_FILES:
                seen.append((name, caller.f_code.co_filename, caller.f_lineno))
            return original(self, *args, **kwargs)

        return wrapped

    for name in READS:
        monkeypatch.setattr(torch.Tensor, name, counting(name, getattr(torch.Tensor, name)))
    getitem = torch.Tensor.__getitem__

    def indexing(self, index):
        parts = index if isinstance(index, tuple) else (index,)
        if any(isinstance(p, torch.Tensor) and p.dtype == torch.bool for p in parts):
            caller = sys._getframe(1)
            if caller.f_code.co_filename in LOOP_FILES:
                seen.append(("mask indexing", caller.f_code.co_filename, caller.f_lineno))
        return getitem(self, index)

    monkeypatch.setattr(torch.Tensor, "__getitem__", indexing)
    return seen


@pytest.fixture(scope="module")
def scene():
    demo = demo_scene(1, 48, 36)
    frame = frame_tensors(demo, 0)
    field, decoder = demo_field(demo, frame)
    return field, decoder, frame, demo_config(), demo.ignore_index


def test_host_reads_are_counted(host_reads):
    """The premise: the counter sees reads made from a loop module."""
    x = torch.ones(3)
    assert finite.all_finite([x])  # bool() inside finite.py
    assert [r[0] for r in host_reads] == ["__bool__"]


@pytest.mark.parametrize("keep_best_pose", [True, False])
def test_tracking_reads_once_per_frame(scene, host_reads, keep_best_pose):
    field, decoder, frame, cfg, ignore = scene
    start = perturb_pose(frame.gt_c2w, 0.01, 0.5, 0)
    counts = []
    for iterations in (2, 5):
        s = dataclasses.replace(tracking_settings(cfg), iterations=iterations,
                                keep_best_pose=keep_best_pose)  # fmt: skip
        host_reads.clear()
        track_frame(field, decoder, frame, start, s, ignore)
        counts.append(len(host_reads))
    assert counts[0] == counts[1] <= 1, host_reads


def test_mapping_reads_once_per_frame(scene, host_reads):
    field, decoder, frame, cfg, ignore = scene
    s = dataclasses.replace(mapping_settings(cfg), prune_at=())  # pruning runs per frame
    radius = float(frame.depth.max()) / cfg.mapping.scene_radius_depth_ratio
    counts = []
    for iterations in (2, 5):
        f = SGField({k: v.detach().clone() for k, v in field.params.items()})
        gen = torch.Generator().manual_seed(1)
        host_reads.clear()
        map_frame(f, decoder, frame, frame.gt_c2w, [], s, iterations, radius, gen, ignore)
        counts.append(len(host_reads))
    # The losses once, the map's finiteness once: per frame, not per iteration.
    assert counts[0] == counts[1] <= 2, host_reads
