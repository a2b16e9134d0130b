"""Run in a fresh process with 4 host devices: a sharded batch against one device.

Usage: ``XLA_FLAGS=--xla_force_host_platform_device_count=4 python sharding_worker.py``.
Prints one JSON line with the comparison and the output sharding.
"""

import json
import os
import sys

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from jax.sharding import Mesh, NamedSharding  # noqa: E402
from jax.sharding import PartitionSpec as P  # noqa: E402

sys.path.insert(0, os.path.dirname(__file__))
from helpers import random_keyframes  # noqa: E402

import se3jax as sj  # noqa: E402

B = 64
sets = [random_keyframes(seed, n=3) for seed in range(B)]
batch = jax.tree.map(lambda *xs: jnp.stack(xs), *sets)
ts = jnp.linspace(0.0, 1.0, 9)


def solve(kf):
    tr = sj.min_accel(kf, certify=False)
    t = kf.times[0] + ts * (kf.times[-1] - kf.times[0])
    return tr.pose(t), tr.info["converged"]


mesh = Mesh(np.array(jax.devices()), ("batch",))
sharded_in = jax.device_put(batch, NamedSharding(mesh, P("batch")))
f = jax.jit(jax.vmap(solve))
compiled = f.lower(sharded_in).compile()
poses_sh, conv_sh = compiled(sharded_in)

one = jax.devices()[0]
poses_1, conv_1 = jax.jit(jax.vmap(solve))(jax.device_put(batch, one))

# The same per-device shapes on one device: each shard against its own solve.
per = B // len(jax.devices())
f16 = jax.jit(jax.vmap(solve))
same_shape_diff = 0.0
for k in range(len(jax.devices())):
    part = jax.tree.map(lambda x, k=k: x[k * per : (k + 1) * per], batch)
    p16, _ = f16(jax.device_put(part, one))
    d = np.max(np.abs(np.asarray(poses_sh)[k * per : (k + 1) * per] - np.asarray(p16)))
    same_shape_diff = max(same_shape_diff, float(d))
member_diff = np.max(
    np.abs(np.asarray(poses_sh) - np.asarray(poses_1)).reshape(B, -1), axis=1
)

hlo = compiled.as_text()
print(
    json.dumps(
        {
            "devices": len(jax.devices()),
            "max_diff": float(
                np.max(np.abs(np.asarray(poses_sh) - np.asarray(poses_1)))
            ),
            "max_diff_same_shapes": same_shape_diff,
            "members_differing": int(np.sum(member_diff > 1e-12)),
            "median_member_diff": float(np.median(member_diff)),
            "all_converged": bool(jnp.all(conv_sh)) and bool(jnp.all(conv_1)),
            "out_spec": str(poses_sh.sharding.spec),
            "out_devices": len(poses_sh.sharding.device_set),
            "shard_shapes": sorted(
                {str(s.data.shape) for s in poses_sh.addressable_shards}
            ),
            "hlo_per_device_batch": f"f64[{B // len(jax.devices())},9,4,4]" in hlo,
        }
    )
)
