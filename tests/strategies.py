"""Hypothesis strategies for poses and twists, near-identity and near-π included."""

import numpy as np
from helpers import np_exp
from hypothesis import strategies as st


@st.composite
def unit_axes(draw):
    v = np.array(draw(st.lists(st.floats(-1, 1), min_size=3, max_size=3)))
    n = np.linalg.norm(v)
    if n < 1e-3:
        return np.array([0.0, 0.0, 1.0])
    return v / n


@st.composite
def angles(draw, max_angle=np.pi):
    """Rotation angles in [0, max_angle], with extra weight on 0⁺ and π⁻."""
    kind = draw(st.sampled_from(["tiny", "small", "generic", "near_pi"]))
    if kind == "tiny":
        return draw(st.floats(0, 1e-6))
    if kind == "small":
        return draw(st.floats(1e-6, 0.5))
    if kind == "near_pi":
        return max_angle - draw(st.floats(1e-7, 1e-2))
    return draw(st.floats(0.5, max_angle - 1e-2))


@st.composite
def twists(draw, max_angle=np.pi, scale=3.0):
    """Twists (ω, v) whose rotation angle is below ``max_angle``."""
    w = draw(unit_axes()) * draw(angles(max_angle))
    v = np.array(draw(st.lists(st.floats(-scale, scale), min_size=3, max_size=3)))
    return np.concatenate([w, v])


@st.composite
def poses(draw):
    """Random poses as 4x4 float64 numpy arrays (rotation up to π)."""
    return np_exp(draw(twists()))
