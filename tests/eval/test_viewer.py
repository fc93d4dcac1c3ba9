"""gs3lam-view: the viser server starts and serves its page, headless."""

from __future__ import annotations

import importlib.util
import socket
import urllib.request

import numpy as np
import pytest

from gs3lam.io.ply import gaussian_ply_array


def test_splat_covariances_from_the_ply_record():
    """Rotation 90 deg about z, scales (1, 2, 3): covariance diag(4, 1, 9)."""
    pytest.importorskip("viser", reason="viser (the viewer extra) is not installed")
    from gs3lam.eval.viewer import splats_from_ply

    c = np.sqrt(0.5)
    quat, rgb = np.array([[c, 0, 0, c]]), np.array([[0.2, 0.4, 0.6]])
    v = gaussian_ply_array(np.zeros((1, 3)), np.log([[1.0, 2.0, 3.0]]), quat, np.zeros(1), rgb)
    s = splats_from_ply(v)
    assert np.allclose(s["covariances"][0], np.diag([4.0, 1.0, 9.0]), atol=1e-5)
    assert np.allclose(s["rgbs"][0], [0.2, 0.4, 0.6], atol=1e-6)
    assert np.allclose(s["opacities"], 0.5)


def test_server_serves_its_page(demo_run):
    pytest.importorskip("viser", reason="viser (the viewer extra) is not installed")
    from gs3lam.eval.viewer import serve

    with socket.socket() as probe:  # a free port
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    server = serve(demo_run, "127.0.0.1", port)
    try:
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=20) as reply:
            assert reply.status == 200
            page = reply.read(2000).decode("utf-8", "replace").lower()
        assert "<html" in page
    finally:
        server.stop()


def test_cli_without_viser_says_what_to_install(monkeypatch, capsys, demo_run):
    from gs3lam.cli import view

    real = importlib.util.find_spec
    monkeypatch.setattr(view.importlib.util, "find_spec",
                        lambda name, *a: None if name == "viser" else real(name, *a))  # fmt: skip
    assert view.main([str(demo_run)]) == 2
    assert "pip install 'gs3lam[viewer]'" in capsys.readouterr().err


def test_cli_names_a_missing_run(capsys, tmp_path):
    pytest.importorskip("viser", reason="viser (the viewer extra) is not installed")
    from gs3lam.cli import view

    assert view.main([str(tmp_path / "nowhere"), "--port", "0"]) == 2
    assert str(tmp_path / "nowhere" / "map.ply") in capsys.readouterr().err
