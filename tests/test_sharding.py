"""A batch sharded over 4 (virtual CPU) devices gives the one-device results.

XLA fixes the device count at start-up, so the check runs in a fresh process
(``sharding_worker.py``) with ``--xla_force_host_platform_device_count=4``.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest


@pytest.mark.slow
def test_sharded_batch_matches_one_device_and_is_partitioned():
    worker = Path(__file__).with_name("sharding_worker.py")
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4")
    env["JAX_PLATFORMS"] = "cpu"
    out = subprocess.run(
        [sys.executable, str(worker)],
        env=env,
        capture_output=True,
        text=True,
        timeout=900,
        check=True,
    )
    res = json.loads(out.stdout.strip().splitlines()[-1])
    print(res)
    assert res["devices"] == 4
    assert res["all_converged"]
    # Each device solved its own 16 members: same arithmetic, same answer.
    assert res["max_diff"] <= 1e-12
    assert res["out_spec"] == "PartitionSpec('batch',)"
    assert res["out_devices"] == 4
    assert res["shard_shapes"] == ["(16, 9, 4, 4)"]
    # The compiled module itself works on per-device shapes (SPMD-partitioned).
    assert res["hlo_per_device_batch"]
