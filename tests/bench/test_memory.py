import time

import pytest
import torch

from gs3lam.bench.memory import CPU_SAMPLE_INTERVAL_S, measure_peak_memory


def test_cpu_peak_sees_a_temporary_allocation():
    with measure_peak_memory(torch.device("cpu")) as peak:
        for _ in range(3):
            block = torch.ones(16 * 2**20)  # 64 MiB, freed again below
            block.add_(1.0)
            # Held for 20 sampling intervals, so that the sampler thread gets a core even
            # when the ops' own threads keep both of a 2-core machine's busy (one CI run's
            # sampler missed all three blocks).
            time.sleep(20 * CPU_SAMPLE_INTERVAL_S)
            del block
    if peak.bytes is None:
        pytest.skip("no /proc/self/statm on this platform")
    assert peak.bytes >= 32 * 2**20
