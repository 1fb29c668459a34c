"""LuGre friction (docs/model.md §2.7): steady state, the exponential bristle update, and its numba kernel."""

import numba
import numpy as np
import pytest

from hil.energy.friction import (
    lugre_friction,
    lugre_step,
    lugre_step_kernel,
    steady_state_friction,
    stribeck_deflection,
    stribeck_deflection_kernel,
)
from hil.leg.params import LUGRE_PLAUSIBLE, LUGRE_PRINTED

pytestmark = pytest.mark.compute  # nothing here is timed by the wall clock (tests/conftest.py)


def test_steady_state_friction_plausible_set() -> None:
    f = LUGRE_PLAUSIBLE
    assert steady_state_friction(0.0, f) == 0.0
    assert steady_state_friction(1e-9, f) == pytest.approx(f.F_s, rel=1e-6)
    assert steady_state_friction(-1.0, f) == pytest.approx(-f.F_c)
    assert steady_state_friction(0.02, f) * 0.02 == pytest.approx(0.8092, abs=5e-5)


def test_steady_state_includes_sigma2() -> None:
    f = LUGRE_PRINTED
    v = 0.05
    g = stribeck_deflection(v, f)
    assert steady_state_friction(v, f) == pytest.approx(f.sigma0 * g + f.sigma2 * v)


def test_bristle_settles_to_steady_state_force() -> None:
    f = LUGRE_PLAUSIBLE
    v = np.full(200, 0.03)
    F_f = lugre_friction(v, 1e-3, f)
    assert F_f[0] == 0.0
    assert F_f[-1] == pytest.approx(steady_state_friction(0.03, f), rel=1e-9)


def test_exponential_update_is_exact_for_constant_velocity() -> None:
    """Two half steps equal one full step (the update is the ODE's exact flow), also for stiff steps."""
    f = LUGRE_PLAUSIBLE
    for z0, v, h in [(0.0, 0.05, 1e-3), (3e-5, -0.02, 5e-3), (-1e-5, 1e-4, 1e-2)]:
        z_full, _ = lugre_step(z0, v, h, f)
        z_half, _ = lugre_step(z0, v, h / 2, f)
        z_two, _ = lugre_step(z_half, v, h / 2, f)
        assert z_two == pytest.approx(z_full, rel=1e-12, abs=1e-18)


def test_step_matches_fine_explicit_integration() -> None:
    f = LUGRE_PLAUSIBLE
    z0, v, h = 1e-5, 0.01, 2e-3
    z = z0
    n = 200000
    for _ in range(n):
        z += (v - abs(v) * z / stribeck_deflection(v, f)) * h / n
    z_next, F_f = lugre_step(z0, v, h, f)
    assert z_next == pytest.approx(z, rel=1e-4)
    assert F_f == pytest.approx(f.sigma0 * z_next + f.sigma1 * (z_next - z0) / h, rel=1e-12)


def test_zero_velocity_keeps_bristle_state() -> None:
    z_next, F_f = lugre_step(2e-5, 0.0, 1e-3, LUGRE_PLAUSIBLE)
    assert z_next == 2e-5
    assert F_f == pytest.approx(LUGRE_PLAUSIBLE.sigma0 * 2e-5)


def test_bad_step_rejected() -> None:
    with pytest.raises(ValueError, match="h must be > 0"):
        lugre_step(0.0, 0.01, 0.0)
    with pytest.raises(ValueError, match="strictly increasing"):
        lugre_friction(np.zeros(3), np.array([1e-3, 0.0]))


def test_numba_kernels_equal_wrappers() -> None:
    step = numba.njit(lugre_step_kernel)
    deflect = numba.njit(stribeck_deflection_kernel)
    rng = np.random.default_rng(1)
    for f in (LUGRE_PLAUSIBLE, LUGRE_PRINTED):
        for z, v, h in zip(rng.normal(0, 4e-5, 20), rng.normal(0, 0.05, 20), rng.uniform(1e-5, 2e-3, 20), strict=True):
            z_n, F_n = step(z, v, h, f.v_s, f.F_c, f.F_s, f.sigma0, f.sigma1, f.sigma2)
            z_w, F_w = lugre_step(z, v, h, f)
            assert z_n == pytest.approx(float(z_w), rel=1e-9, abs=1e-18)
            assert F_n == pytest.approx(float(F_w), rel=1e-10, abs=1e-9)
            assert deflect(v, f.v_s, f.F_c, f.F_s, f.sigma0) == pytest.approx(float(stribeck_deflection(v, f)))
