"""Travel-time model: Greenshields speed and the paper's AoI-weighted travel time (eq. 2)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from carshare_env.core.travel_time import aoi_weighted, greenshields_speed, t_dynamic, t_free

V_FREE, K_MAX, V_MIN, LENGTH = 13.9, 0.15, 0.5, 120.0


def test_greenshields_free_speed_at_zero_density():
    assert greenshields_speed(V_FREE, 0.0, K_MAX, V_MIN) == pytest.approx(V_FREE)


def test_greenshields_linear_in_between():
    assert greenshields_speed(V_FREE, K_MAX / 2, K_MAX, V_MIN) == pytest.approx(V_FREE / 2)


@pytest.mark.parametrize("k", [K_MAX, 0.99 * K_MAX, 2 * K_MAX, 10.0])
def test_greenshields_floor_at_v_min(k):
    assert greenshields_speed(V_FREE, k, K_MAX, V_MIN) == pytest.approx(V_MIN)


def test_greenshields_vectorized_and_never_below_v_min():
    k = np.linspace(0.0, 3 * K_MAX, 50)
    v = greenshields_speed(V_FREE, k, K_MAX, V_MIN)
    assert v.shape == k.shape
    assert (v >= V_MIN).all() and (v <= V_FREE).all()
    assert (np.diff(v) <= 1e-12).all()  # non-increasing in density


def test_t_dynamic_at_zero_density_is_t_free():
    lengths = np.array([10.0, 100.0, 333.3])
    speeds = np.array([5.6, 8.3, 13.9])
    np.testing.assert_allclose(
        t_dynamic(lengths, speeds, np.zeros(3), K_MAX, V_MIN), t_free(lengths, speeds)
    )
    np.testing.assert_allclose(t_free(lengths, speeds), lengths / speeds)


def test_t_dynamic_at_jam_is_length_over_v_min():
    assert t_dynamic(LENGTH, V_FREE, K_MAX, K_MAX, V_MIN) == pytest.approx(LENGTH / V_MIN)


@pytest.mark.parametrize("aoi", [0.0, 5.0, 1e6])
def test_eq2_beta_zero_is_t_dynamic_exactly(aoi):
    t_dyn = np.array([30.0, 12.0, 240.0])
    t_fr = np.array([10.0, 12.0, 8.6])
    out = aoi_weighted(t_dyn, t_fr, np.full(3, aoi), 0.0)
    assert np.array_equal(out, t_dyn)
    assert out is not t_dyn  # a copy, not the caller's array


def test_eq2_beta_zero_as_array_is_t_dynamic():
    t_dyn = np.array([30.0, 12.0])
    out = aoi_weighted(t_dyn, np.array([10.0, 5.0]), np.array([3.0, 1e9]), np.zeros(2))
    np.testing.assert_array_equal(out, t_dyn)


def test_eq2_aoi_zero_is_t_dynamic():
    out = aoi_weighted(np.array([30.0]), np.array([10.0]), np.array([0.0]), 0.02)
    np.testing.assert_allclose(out, [30.0])


@pytest.mark.parametrize("beta", [0.001, 0.02, 1.0])
def test_eq2_large_aoi_gives_t_free(beta):
    t_dyn = np.array([30.0, 240.0])
    t_fr = np.array([10.0, 8.6])
    out = aoi_weighted(t_dyn, t_fr, np.full(2, 1e7), beta)
    np.testing.assert_allclose(out, t_fr, rtol=0, atol=1e-9)


def test_eq2_formula_value():
    beta, aoi = 0.02, 50.0
    expected = (30.0 - 10.0) * np.exp(-beta * aoi) + 10.0
    assert aoi_weighted(30.0, 10.0, aoi, beta) == pytest.approx(expected)


@settings(deadline=None, max_examples=200)
@given(
    length=st.floats(1.0, 5000.0),
    v_free=st.floats(0.6, 70.0),
    k_max=st.floats(0.01, 1.0),
    k_frac=st.floats(0.0, 1.0),
    aoi=st.floats(0.0, 1e7),
    beta=st.floats(0.0, 10.0),
)
def test_eq2_lies_between_t_free_and_t_dynamic(length, v_free, k_max, k_frac, aoi, beta):
    v_min = 0.5
    k = k_frac * k_max
    tf = float(t_free(length, v_free))
    td = float(t_dynamic(length, v_free, k, k_max, v_min))
    assert td >= tf * (1 - 1e-12)
    t = float(aoi_weighted(td, tf, aoi, beta))
    tol = 1e-9 * td
    assert tf - tol <= t <= td + tol


# ---------------------------------------------------------------------- the compiled twins
def _bits(x) -> np.ndarray:
    return np.asarray(x, dtype=np.float64).view(np.uint64)


def _engines(f):
    """The scalar twin as the compiled engine runs it, and as plain Python."""
    return [f, f.py_func] if hasattr(f, "py_func") else [f]


def _edges(n: int = 3000, seed: int = 7):
    rng = np.random.default_rng(seed)
    v_free = rng.uniform(1.0, 30.0, n)
    k_max = rng.uniform(0.05, 0.3, n)
    k = rng.uniform(0.0, 1.5, n) * k_max  # free flow, congested, past the jam density
    k[::7] = 0.0
    k[::11] = k_max[::11]
    length = rng.uniform(5.0, 800.0, n)
    v_min = np.where(rng.random(n) < 0.1, 40.0, 0.5)  # a floor above a slow street's v_free
    return v_free, k, k_max, length, v_min


def test_greenshields_scalar_twin_equals_the_numpy_function():
    from carshare_env.core.travel_time import greenshields_speed_scalar

    v_free, k, k_max, _, v_min = _edges()
    want = greenshields_speed(v_free, k, k_max, v_min)
    for f in _engines(greenshields_speed_scalar):
        got = [f(v_free[e], k[e], k_max[e], v_min[e]) for e in range(len(k))]
        np.testing.assert_array_equal(_bits(got), _bits(want))


def test_t_dynamic_scalar_twin_equals_the_numpy_function():
    from carshare_env.core.travel_time import t_dynamic_scalar

    v_free, k, k_max, length, v_min = _edges()
    want = t_dynamic(length, v_free, k, k_max, v_min)
    for f in _engines(t_dynamic_scalar):
        got = [f(length[e], v_free[e], k[e], k_max[e], v_min[e]) for e in range(len(k))]
        np.testing.assert_array_equal(_bits(got), _bits(want))


@pytest.mark.parametrize("beta", [0.001, 0.01, 0.3])
def test_eq2_scalar_twin_equals_the_numpy_function_given_numpys_exp(beta):
    from carshare_env.core.travel_time import aoi_weighted_scalar

    v_free, k, k_max, length, v_min = _edges()
    t_dyn, t_fr = t_dynamic(length, v_free, k, k_max, v_min), t_free(length, v_free)
    aoi = np.random.default_rng(3).integers(0, 4000, len(k)) * 0.5
    want = aoi_weighted(t_dyn, t_fr, aoi, beta)
    factor = np.exp(-beta * aoi)  # numpy's own factors, as the compiled engine's table holds
    for f in _engines(aoi_weighted_scalar):
        got = [f(t_dyn[e], t_fr[e], factor[e]) for e in range(len(k))]
        np.testing.assert_array_equal(_bits(got), _bits(want))


@pytest.mark.parametrize("n_edges", [1, 7, 8, 127, 128, 129, 1000, 4097])
def test_spatial_mean_aoi_scalar_twin_equals_the_numpy_function(n_edges):
    from carshare_env.core.metrics import spatial_mean_aoi, spatial_mean_aoi_scalar

    rng = np.random.default_rng(n_edges)
    u_prime = rng.uniform(0.0, 900.0, 5000)
    edges = np.sort(rng.choice(len(u_prime), n_edges, replace=False))
    for t in (0.0, 450.5, 1200.0):
        want = spatial_mean_aoi(t, u_prime, edges)
        for f in _engines(spatial_mean_aoi_scalar):
            got = f(t, u_prime, edges, np.empty(n_edges))
            assert _bits(got) == _bits(want), (t, got, want)
