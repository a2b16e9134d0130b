"""Learning through interpolation: recover keyframes from an observed motion.

Usage: python scripts/learn_keyframes.py [--steps 400] [--plot loss.png]

An observed motion is the minimum-acceleration curve (Park–Brockett, β/α =
0.5) through four spatial keyframes with end twists, sampled at 41 times.
Starting from interior keyframes that are wrong by 0.5 rad (and a random
translation), optax's Adam fits the two interior keyframes (as tangent
corrections ``Pᵢ exp(ξᵢ)``) to the observed poses. (Fitting β/α jointly does
not work: measured, the loss falls from 0.45 to 6e-9 with β/α stuck at 0.94
against the true 0.5 — the sampled poses barely depend on the ratio once the
keyframes are free.) Every loss evaluation solves the minimum-acceleration problem;
its gradient comes from implicit differentiation at the optimum
(``se3jax._solver.implicit``), not from back-propagation through the solver.

Prints the loss curve and the recovered keyframes' error; with
``--plot`` writes the loss curve as a PNG.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax

jax.config.update("jax_enable_x64", True)

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "tests"))
from helpers import random_keyframes  # noqa: E402

import se3jax as sj  # noqa: E402

TRUE_RATIO = 0.5  # β/α of the observed motion
NUM_OBS = 41


def setup(seed=3):
    kf = random_keyframes(seed, n=4, spread=1.0)
    # certify=False: the same compiled program as the final eager loss below
    # (the certificate would be a second, larger compilation nothing reads).
    truth = sj.min_accel(kf, sj.ParkBrockett(1.0, TRUE_RATIO), certify=False)
    ts = jnp.linspace(kf.times[0], kf.times[-1], NUM_OBS)
    observed = truth.pose(ts)
    rng = np.random.default_rng(seed)
    wrong = rng.normal(size=(2, 6))
    wrong *= 0.5 / np.linalg.norm(wrong[:, :3], axis=1, keepdims=True)  # 0.5 rad
    start = kf.poses.at[1:3].set(kf.poses[1:3] @ sj.lie.exp(jnp.asarray(wrong)))
    return kf, ts, observed, start


def make_loss(kf, ts, observed, start):
    def loss(params):
        poses = start.at[1:3].set(start[1:3] @ sj.lie.exp(params["xi"]))
        k = sj.Keyframes(poses, kf.times, kf.twist_start, kf.twist_end)
        metric = sj.ParkBrockett(1.0, TRUE_RATIO)
        tr = sj.min_accel(k, metric, certify=False)
        d = tr.pose(ts)[:, :3, :] - observed[:, :3, :]
        return jnp.mean(jnp.sum(d * d, axis=(-1, -2))), (poses, tr.info["converged"])

    return loss


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--plot", default=None, help="write the loss curve to this PNG")
    args = ap.parse_args(argv)

    kf, ts, observed, start = setup()
    loss = make_loss(kf, ts, observed, start)
    params = {"xi": jnp.zeros((2, 6))}
    opt = optax.adam(optax.exponential_decay(0.05, args.steps, 0.05))
    state = opt.init(params)

    @jax.jit
    def step(params, state):
        (value, (poses, ok)), g = jax.value_and_grad(loss, has_aux=True)(params)
        updates, state = opt.update(g, state, params)
        return optax.apply_updates(params, updates), state, value, poses, ok

    t = time.perf_counter()
    history = []
    all_ok = True
    for i in range(args.steps):
        params, state, value, poses, ok = step(params, state)
        history.append(float(value))
        all_ok &= bool(ok)
        if i == 0:
            print(f"compiled in {time.perf_counter() - t:.1f} s", flush=True)
        if i % 25 == 0 or i == args.steps - 1:
            print(f"step {i:4d}  loss {history[-1]:.3e}", flush=True)
    final, (poses, _) = loss(params)
    key_err = float(jnp.max(jnp.abs(poses[1:3] - kf.poses[1:3])))
    result = {
        "initial_loss": history[0],
        "final_loss": float(final),
        "keyframe_error": key_err,
        "all_solves_converged": all_ok,
        "seconds": time.perf_counter() - t,
    }
    print(
        f"loss {result['initial_loss']:.3e} -> {result['final_loss']:.3e}; interior "
        f"keyframes off by {key_err:.2e} (max matrix entry); every solve "
        f"converged: {all_ok}; {result['seconds']:.1f} s"
    )
    if args.plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(5, 3.2))
        ax.semilogy(history)
        ax.set_xlabel("Adam step")
        ax.set_ylabel("mean squared pose error")
        ax.set_title("Recovering two keyframes through min_accel")
        fig.tight_layout()
        fig.savefig(args.plot, dpi=120)
        print(f"wrote {args.plot}")
    return result


if __name__ == "__main__":
    main()
