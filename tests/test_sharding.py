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
    flags = (
        os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=4"
    )
    env = dict(os.environ, XLA_FLAGS=flags.strip())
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
    # Each device solved its own 16 members with the one-device answer. Not
    # bitwise for every member: the partitioned program is compiled apart, and
    # a rounding-level difference can move a stopping decision by one step
    # (measured: 3 members of 64 differ, at most by 1.1e-9; median 9e-16), so
    # the test is the solver tolerance for all, rounding for almost all.
    assert res["max_diff"] <= 1e-8
    assert res["max_diff_same_shapes"] <= 1e-8
    assert res["members_differing"] <= 8
    assert res["median_member_diff"] <= 1e-13
    assert res["out_spec"] in ("P('batch',)", "PartitionSpec('batch',)")
    assert res["out_devices"] == 4
    assert res["shard_shapes"] == ["(16, 9, 4, 4)"]
    # The compiled module itself works on per-device shapes (SPMD-partitioned).
    assert res["hlo_per_device_batch"]
