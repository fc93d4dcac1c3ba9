from __future__ import annotations

import pytest

# A few frames of the embedded demo scene with tiny iteration counts: enough for every output
# file to exist and every metric to be defined, in a few seconds on a CPU.
TINY_RUN = ("data.last_frame=3", "mapping.first_frame_iterations=20", "tracking.iterations=5",
            "mapping.iterations=5", "eval.every=1")  # fmt: skip


@pytest.fixture(scope="session")
def demo_run(tmp_path_factory):
    """Output folder of a finished tiny gs3lam-run on the demo scene (treat as read-only)."""
    from gs3lam.cli.run import main
    from gs3lam.rasterizer._native import native  # noqa: F401 - load before capsys (see slam/)

    out = tmp_path_factory.mktemp("demo_run") / "run"
    argv = ["--config", "demo", "--output", str(out), "--device", "cpu", "--no-progress"]
    assert main(argv + list(TINY_RUN)) == 0
    return out
