"""gs3lam doctor, and what happens on a machine whose GPU this build cannot use (simulated by
monkeypatching torch's CUDA report and the native module's backend report)."""

from __future__ import annotations

import logging
import types

import pytest
import torch

import gs3lam.cli.main as gs3lam_main
import gs3lam.cli.run as cli
import gs3lam.device as device_mod
from gs3lam.cli import doctor
from gs3lam.device import cuda_problem, resolve_device
from gs3lam.rasterizer import _native


@pytest.fixture
def gpu(monkeypatch):
    """A pretend machine with one H100 (sm_90); configure the native build with build()."""
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 1)
    monkeypatch.setattr(torch.cuda, "get_device_capability", lambda index=0: (9, 0))
    monkeypatch.setattr(torch.cuda, "get_device_name", lambda index=0: "NVIDIA H100 (pretend)")
    real = _native.native()
    device_mod._warned.clear()

    def build(backends: list[str], archs: str = ""):
        fake = types.SimpleNamespace(
            backends=lambda: backends, cuda_architectures=lambda: archs,
            built_with_openmp=real.built_with_openmp, max_threads=real.max_threads,
            __file__=real.__file__,
        )  # fmt: skip
        monkeypatch.setattr(_native, "native", lambda: fake)
        _native.check_cuda_device.cache_clear()

    yield build
    _native.check_cuda_device.cache_clear()
    device_mod._warned.clear()


def test_no_gpu_at_all_is_cpu_without_a_warning(caplog):
    if torch.cuda.is_available():
        pytest.skip("this machine has a GPU")
    with caplog.at_level(logging.WARNING):
        assert resolve_device("auto") == torch.device("cpu")
    assert caplog.text == ""
    with pytest.raises(ValueError, match="run.device is 'cuda' but torch sees no CUDA device"):
        resolve_device("cuda")


def test_build_without_cuda_auto_falls_back_with_one_warning(gpu, caplog):
    gpu(["cpu"])
    with caplog.at_level(logging.WARNING):
        assert resolve_device("auto") == torch.device("cpu")
        assert resolve_device("auto") == torch.device("cpu")
    warnings = [r for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1, caplog.text
    assert "uses the CPU" in warnings[0].getMessage()
    assert "built without its CUDA backend" in warnings[0].getMessage()


def test_build_without_cuda_explicit_cuda_is_one_clear_error(gpu):
    gpu(["cpu"])
    with pytest.raises(ValueError, match="run.device is 'cuda' but gs3lam was built without"):
        resolve_device("cuda")
    with pytest.raises(ValueError, match="no CUDA device 3"):
        resolve_device("cuda:3")


def test_wrong_architecture(gpu, caplog):
    gpu(["cpu", "cuda"], "75-real;80-real;86-real")
    problem = cuda_problem(0)
    assert "built for compute capabilities [75, 80, 86]" in problem and "sm_90" in problem
    assert 'GS3LAM_CUDA_ARCHITECTURES="90"' in problem  # says how to fix it
    with caplog.at_level(logging.WARNING):
        assert resolve_device("auto") == torch.device("cpu")
    assert "sm_90" in caplog.text


def test_ptx_of_an_older_architecture_runs(gpu):
    gpu(["cpu", "cuda"], "75-real;86")  # 86 with PTX: JIT-compiled for sm_90
    assert cuda_problem(0) is None
    assert resolve_device("auto") == torch.device("cuda", 0)


def test_rasterize_on_a_gpu_this_build_cannot_use_is_one_error(gpu):
    """What gs3lam.rasterize raises for CUDA tensors here (the check it runs first)."""
    gpu(["cpu"])
    with pytest.raises(RuntimeError, match="built without its CUDA backend.*pass CPU tensors"):
        _native.check_cuda_device(0)


def test_gs3lam_run_device_cuda_stops_before_writing(gpu, tmp_path, capsys):
    gpu(["cpu"])
    out = tmp_path / "run"
    assert cli.main(["--config", "demo", "--device", "cuda", "--output", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "built without its CUDA backend" in err
    assert not out.exists()


# --- doctor -----------------------------------------------------------------------------------


def line(out: str, name: str) -> str:
    """The value of report line `name`."""
    found = [x for x in out.splitlines() if x.startswith(name + "  ")]  # name, then padding
    assert len(found) == 1, (name, out)
    return found[0][len(name) :].strip()


def test_doctor_on_this_machine(capsys):
    rc = gs3lam_main.main(["doctor"])
    out = capsys.readouterr().out
    for name in ("python", "torch", "numpy", "opencv", "gs3lam", "backends", "openmp",
                 "cpu render", "gpu"):  # fmt: skip
        assert any(line.startswith(name) for line in out.splitlines()), (name, out)
    assert line(out, "cpu render") == "ok"
    assert line(out, "torch") == torch.__version__
    if not torch.cuda.is_available():
        assert rc == 0 and "no problems found" in out


def test_doctor_reports_an_unusable_gpu_and_exits_1(gpu, capsys):
    gpu(["cpu"])
    assert doctor.main([]) == 1
    out = capsys.readouterr().out
    assert "NVIDIA H100 (pretend), sm_90: NOT usable by this build" in out
    assert "1 problem(s):" in out and "--device auto falls back to the CPU" in out


def test_doctor_reports_a_wrong_architecture(gpu, capsys):
    gpu(["cpu", "cuda"], "75-real;80-real")
    assert doctor.main([]) == 1
    out = capsys.readouterr().out
    assert line(out, "cuda architectures") == "75-real;80-real"
    assert line(out, "backends") == "cpu, cuda"
    assert "sm_90" in out and "NOT usable" in out


def test_doctor_without_the_native_module(monkeypatch, capsys):
    def missing():
        raise ImportError("gs3lam's native rasterizer (gs3lam._C) is not built (pretend)")

    monkeypatch.setattr(_native, "native", missing)
    assert doctor.main([]) == 1
    out = capsys.readouterr().out
    assert line(out, "native module") == "missing"
    assert "not built (pretend)" in out


def test_doctor_when_a_render_fails(monkeypatch, capsys):
    monkeypatch.setattr(doctor, "_smoke_render", lambda device: f"a test render on {device} "
                        "came out wrong (pretend)")  # fmt: skip
    if torch.cuda.is_available():
        pytest.skip("this machine has a GPU")
    assert doctor.main([]) == 1
    assert "came out wrong (pretend)" in capsys.readouterr().out


def test_doctor_is_registered():
    assert gs3lam_main.TOOLS["doctor"] == "gs3lam.cli.doctor"
