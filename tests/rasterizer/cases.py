"""The named scenes the forward and backward comparisons run on, analysed once per session."""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass

from .margins import Margins, analyse
from .scenes import Scene, layered_planes_scene, random_scene, tilted_grid_scene


@dataclass(frozen=True)
class Case:
    build: Callable[[], Scene]
    min_opaque_fraction: float  # pixels with alpha > 0.5 (float64 reference)
    exercises: tuple[str, ...] = ()  # edges the scene must actually exercise


CASES: dict[str, Case] = {
    "random-iso": Case(
        lambda: random_scene(400, seed=0, isotropic=True), 0.3, ("cut", "clamp", "jacobian")
    ),
    "random-aniso": Case(
        lambda: random_scene(400, seed=1, isotropic=False), 0.3, ("cut", "clamp", "jacobian")
    ),
    "grid-iso": Case(lambda: tilted_grid_scene(seed=2, isotropic=True), 0.5, ("cut",)),
    "grid-aniso": Case(lambda: tilted_grid_scene(seed=3, isotropic=False), 0.5, ("cut",)),
    "layers-iso": Case(lambda: layered_planes_scene(seed=4, isotropic=True), 0.9, ("cut", "stop")),
    "layers-aniso": Case(
        lambda: layered_planes_scene(seed=5, isotropic=False), 0.9, ("cut", "stop")
    ),
}

MAX_RISKY_FRACTION = 0.05


@functools.cache
def prepared(name: str) -> tuple[Scene, Margins]:
    scene = CASES[name].build()
    return scene, analyse(scene)


def check_exercised(margins: Margins, what: tuple[str, ...]) -> None:
    counts = {
        "cut": margins.n_cut_pairs,
        "clamp": margins.n_clamped_pairs,
        "stop": margins.n_stopped_pixels,
        "jacobian": int((margins.jacobian_clamped & margins.contributing).sum()),
    }
    for key in what:
        assert counts[key] > 0, f"scene does not exercise the {key} edge: {margins.summary()}"
