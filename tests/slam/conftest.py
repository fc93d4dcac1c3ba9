import pytest


def pytest_configure(config):
    config.addinivalue_line(
        "markers", "slow: runs the SLAM system end to end (several seconds or more on a CPU)"
    )


@pytest.fixture(scope="session", autouse=True)
def native_extension_loaded():
    """Load the native rasterizer before any test captures sys.stdout with capsys.

    In the editable dev install, the first import of gs3lam._C may rebuild it, and the
    rebuild hands sys.stdout to a subprocess: under capsys that has no fileno() and the
    import fails (seen by gs3lam-run as "error: fileno").
    """
    from gs3lam.rasterizer._native import native

    native()
