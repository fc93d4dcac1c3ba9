def pytest_configure(config):
    config.addinivalue_line(
        "markers", "slow: runs the SLAM system end to end (several seconds or more on a CPU)"
    )
