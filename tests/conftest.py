"""Test configuration: float64 available, hypothesis tuned for jitted code."""

import os

# The compiler options se3jax uses for its own entry points (se3jax/_util/compile.py),
# for the whole process: many tests jit their own functions around se3jax, and
# the suite is compile-bound. Set before JAX starts a backend.
#
# And LLVM's optimisation level 0 for the generated CPU code: the suite spends
# most of its time compiling, and its programs run for milliseconds. Measured
# on the CI-class Xeon (2 cores, idle): the hermite gradient program of
# test_gradients compiles in 114 s instead of 181 s, the fd one in 39 s instead
# of 70 s, a forward solve in 20 s instead of 27 s; they run 2–4x slower (a
# forward solve 46 ms instead of 17 ms). XLA's own optimisations (fusion,
# algebraic simplification) still run, so what is computed is the same
# program; benchmarks (scripts/) never use this setting.
if "xla_cpu_use_fusion_emitters" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (
        os.environ.get("XLA_FLAGS", "") + " --xla_cpu_use_fusion_emitters=false"
    ).strip()
if "xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] += " --xla_backend_optimization_level=0"
# And without XLA's two while-loop optimisations (hoisting loop-invariant code,
# pruning loop state): at level 0 they take about a third of XLA's time on
# se3jax's solver loops, and they only move or drop computations, never change
# them. BENCHMARKS.md, "Compile time: where it goes".
if "xla_disable_hlo_passes" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] += (
        " --xla_disable_hlo_passes=while-loop-invariant-code-motion,simplify-while-loops"
    )
# And XLA's CPU preset for compile time (also in sj.compiler_options(), here
# for the programs the tests jit themselves): 15% less XLA time on the
# min_jerk and min_accel tests at level 0. Only on a jaxlib known to have it:
# XLA aborts on an unknown flag.
if "xla_cpu_opt_preset" not in os.environ["XLA_FLAGS"]:
    from importlib.metadata import version as _version

    if tuple(int(p) for p in _version("jaxlib").split(".")[:2]) >= (0, 10):
        os.environ["XLA_FLAGS"] += " --xla_cpu_opt_preset=CPU_OPT_PRESET_FAST_COMPILE"

# A persistent XLA compilation cache shared by every process of a test run:
# the README's command runs one pytest per file, and several files (and the
# subprocesses and notebook kernels they start, which inherit the variable)
# compile the same programs. Entries are keyed by the program, the compile
# options, XLA_FLAGS and the jaxlib version, so a stale entry cannot be hit;
# programs with host callbacks are never cached. Set the variable to choose
# another directory (or JAX_ENABLE_COMPILATION_CACHE=false to turn it off).
os.environ.setdefault(
    "JAX_COMPILATION_CACHE_DIR",
    os.path.join(os.path.dirname(os.path.dirname(__file__)), ".jax_cache"),
)
# Every program, however quick to compile: the small ones (validation, warm
# starts, sampling) recur in most files.
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")

import jax
import numpy as np
import pytest
from hypothesis import HealthCheck, settings

jax.config.update("jax_enable_x64", True)

settings.register_profile(
    "se3jax",
    deadline=None,
    max_examples=40,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
settings.load_profile("se3jax")

DTYPES = [np.float32, np.float64]


@pytest.fixture(params=DTYPES, ids=["f32", "f64"])
def dtype(request):
    return request.param


def tol(dtype, f64=1e-10, f32=1e-4):
    """A tolerance suited to ``dtype``."""
    return f64 if np.dtype(dtype) == np.float64 else f32


def _memory_maps() -> int | None:
    try:
        with open("/proc/self/maps", "rb") as f:
            return sum(1 for _ in f)
    except OSError:
        return None


_MAPS_LIMIT = 30_000  # well below Linux's default vm.max_map_count (65530)


@pytest.fixture(autouse=True)
def _release_compiled_code():
    """Drop compiled executables when the process holds too many memory maps.

    Every XLA CPU executable holds a few thousand memory mappings; a module's
    worth can exceed Linux's default ``vm.max_map_count`` and XLA aborts.
    Clearing only when the count is high keeps programs that later tests share
    compiled (clearing re-traces and re-lowers them); where the count cannot
    be read, every test clears.
    """
    yield
    maps = _memory_maps()
    if maps is None or maps > _MAPS_LIMIT:
        jax.clear_caches()
