import pytest
import torch

from gs3lam.bench.memory import measure_peak_memory


def test_cpu_peak_sees_a_temporary_allocation():
    with measure_peak_memory(torch.device("cpu")) as peak:
        for _ in range(3):
            block = torch.ones(16 * 2**20)  # 64 MiB, freed again below
            block.add_(1.0)
            del block
    if peak.bytes is None:
        pytest.skip("no /proc/self/statm on this platform")
    assert peak.bytes >= 32 * 2**20
