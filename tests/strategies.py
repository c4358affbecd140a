"""Shared hypothesis strategies and helpers for the tests."""

from __future__ import annotations

import numpy as np
from hypothesis import strategies as st

from funnelgrasp.plant import FingerParams

#: Physically sensible ranges around Table II (a finger of 3-15 cm).
finger_params = st.builds(
    FingerParams,
    l_p=st.floats(0.03, 0.15),
    l_d=st.floats(0.03, 0.15),
    r_p=st.floats(0.005, 0.03),
    r_d=st.floats(0.005, 0.03),
    m_p=st.floats(0.005, 0.05),
    m_d=st.floats(0.005, 0.05),
    k_p=st.floats(0.01, 0.5),
    k_d=st.floats(0.01, 0.5),
    q_p0=st.floats(-1.0, 2.0),
    q_d0=st.floats(-1.0, 2.0),
    d_p=st.floats(0.0, 0.02),
    d_d=st.floats(0.0, 0.02),
)

angles = st.floats(-np.pi, np.pi)
rates = st.floats(-20.0, 20.0)
joint_pairs = st.tuples(angles, angles).map(np.array)
rate_pairs = st.tuples(rates, rates).map(np.array)
