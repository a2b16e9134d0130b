"""The Taylor-coefficient functions and their closed-form derivatives (se3jax/lie/taylor.py)."""

from fractions import Fraction
from math import factorial

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from se3jax.lie import taylor as tl

# θ² at 0, near it, on both sides of each dtype's switch (0.3² and 1²), of the
# tail members' switch (4²), at π² and beyond (θ = 6, near 2π).
S = [0.0, 1e-6, 0.01, 0.0899, 0.0901, 0.5, 0.999, 1.001, 2.0, np.pi**2, 15.9, 16.1]
S += [25.0, 36.0]


def _series_weights(name):
    # f(s) = Σ_j w_j (−s)^j for each function.
    if name == "coef_e":
        return lambda j: Fraction(j + 1, factorial(2 * j + 5))
    n = {"sinc": 1, "one_minus_cos_over_sq": 2, "sin_residual_over_cube": 3}
    n = n.get(name, 4)
    return lambda j: Fraction(1, factorial(2 * j + n))


def _series(weight, s, order, terms=80):
    # The order-th derivative of Σ_j w_j (−s)^j, exactly in rationals.
    s = Fraction(s)
    total = Fraction(0)
    for j in range(order, terms):
        total += (
            weight(j)
            * (-1) ** j
            * Fraction(factorial(j), factorial(j - order))
            * s ** (j - order)
        )
    return float(total)


FUNCTIONS = [
    "sinc",
    "one_minus_cos_over_sq",
    "sin_residual_over_cube",
    "coef_d",
    "coef_e",
]


@pytest.mark.parametrize("name", FUNCTIONS)
def test_values_and_three_derivatives_match_the_series(name, dtype):
    # The derivative rule F_n' = (n F_{n+2} − F_{n+1})/2 is exact, so the
    # derivatives are as accurate as the values, at every order, in both
    # branches and at the switch (autodiff of the direct formula lost up to
    # 1e-3 of the third derivative in float64 and all of it in float32).
    f = getattr(tl, name)
    x = jnp.asarray(S, dtype)
    w = _series_weights(name)
    f64 = dtype == np.float64
    tol = [5e-12, 5e-12, 5e-12, 5e-12] if f64 else [2e-5, 1e-4, 1e-4, 1e-4]
    # (float64: the direct formulas of the values lose eps/θ⁵ just above the
    # switch, 1e-12 for coef_e; the derivatives inherit no more than that.)
    # Relative error, floored where the function crosses zero (θ = π, 2π):
    # there float32's rounding of θ itself is the error.
    floor = 1e-3 if f64 else 1e-2
    for order in range(4):
        ref = np.array([_series(w, float(s), order) for s in np.asarray(x, np.float64)])
        got = np.asarray(jax.vmap(f)(x), np.float64)
        err = np.abs(got - ref) / np.maximum(np.abs(ref), floor * np.max(np.abs(ref)))
        assert np.all(np.isfinite(got)), (name, order)
        assert np.max(err) < tol[order], (
            name,
            order,
            S[int(np.argmax(err))],
            np.max(err),
        )
        f = jax.grad(f)


@pytest.mark.parametrize("n", [1, 2, 5, 6, 7, 8, 9, 11])
def test_family_members_match_the_series(n, dtype):
    x = jnp.asarray(S, dtype)
    ref = np.array(
        [
            _series(lambda j: Fraction(1, factorial(2 * j + n)), float(s), 0)
            for s in np.asarray(x, np.float64)
        ]
    )
    got = np.asarray(tl.family(n)(x), np.float64)
    tol, floor = (1e-13, 1e-3) if dtype == np.float64 else (1e-5, 1e-2)
    np.testing.assert_allclose(
        got, ref, rtol=tol, atol=tol * floor * np.max(np.abs(ref))
    )


def test_family_rejects_bad_members():
    with pytest.raises(ValueError, match="F_0"):
        tl.family(0)


@pytest.mark.parametrize("name", [*FUNCTIONS, "coef_k"])
def test_derivative_rule_against_finite_differences(name):
    # Independent of the series: central differences of the values.
    f = getattr(tl, name)
    for s in (0.05, 0.7, 3.0, 20.0):
        h = 1e-5 * max(1.0, s)
        fd = (float(f(jnp.float64(s + h))) - float(f(jnp.float64(s - h)))) / (2 * h)
        assert abs(float(jax.grad(f)(jnp.float64(s))) - fd) <= 1e-8 * max(1.0, abs(fd))


@pytest.mark.parametrize("batch", [(), (3,), (2, 1, 4)])
def test_shapes_and_vmap(batch, dtype):
    x = jnp.asarray(np.linspace(0.0, 12.0, int(np.prod(batch))).reshape(batch), dtype)
    for name in FUNCTIONS:
        f = getattr(tl, name)
        y = f(x)
        assert y.shape == batch and y.dtype == dtype
        g = jax.grad(lambda z, f=f: jnp.sum(f(z)))(x)
        assert g.shape == batch and g.dtype == dtype


def _bernoulli(n):
    B = [Fraction(1)] + [Fraction(0)] * n
    for m in range(1, n + 1):
        B[m] = -sum(
            Fraction(factorial(m + 1), factorial(k) * factorial(m + 1 - k)) * B[k]
            for k in range(m)
        ) / (m + 1)
    return B


def test_coef_k_and_its_derivatives_match_the_series(dtype):
    # k(s) = (1 − (θ/2)cot(θ/2))/θ² = Σ_j B_{2j+2}/(2j+2)! (−s)^j; its
    # derivatives from the rational rule k' = (1 − 12k + 4sk²)/(8s) above its
    # switch, its Taylor polynomial below (radius 4π²: θ ≤ 4 here). Nested
    # autodiff of coef_k through the third derivative; coef_k_derivatives
    # (and its own derivative, the next order) through the fourth.
    B = _bernoulli(130)
    w = lambda j: B[2 * j + 2] / factorial(2 * j + 2)  # noqa: E731
    s = [x for x in S if x <= 16.1]
    x = jnp.asarray(s, dtype)
    f64 = dtype == np.float64
    # (Autodiff of the trigonometric formula lost 6e-6 of the third
    # derivative in float64, 1e-4 of the second in float32.)
    tol = [5e-14, 1e-13, 5e-12, 3e-10] if f64 else [5e-7, 3e-6, 3e-5, None]
    tol_rule = [5e-14, 1e-13, 1e-14, 1e-14, 2e-14] if f64 else [5e-7] * 3 + [3e-6, 1e-5]
    listed = tl.coef_k_derivatives(x, 4)
    grad_of_list = jax.vmap(jax.grad(lambda t: tl.coef_k_derivatives(t, 3)[3]))(x)
    f = tl.coef_k
    for order in range(5):
        ref = np.array(
            [_series(w, float(v), order, terms=60) for v in np.asarray(x, np.float64)]
        )
        got = [(np.asarray(listed[order], np.float64), tol_rule[order])]
        if order < 4 and tol[order] is not None:
            got.append((np.asarray(jax.vmap(f)(x), np.float64), tol[order]))
        if order == 4:
            got.append((np.asarray(grad_of_list, np.float64), tol_rule[order]))
        for g, t in got:
            err = np.abs(g - ref) / np.abs(ref)
            assert np.all(np.isfinite(g)), order
            assert np.max(err) < t, (order, s[int(np.argmax(err))], np.max(err))
        f = jax.grad(f)
    for order in range(4):  # the lower orders alone: the same values
        for a, b in zip(tl.coef_k_derivatives(x, order), listed, strict=False):
            np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="order must be an int >= 0"):
        tl.coef_k_derivatives(x, -1)
