"""Model P, model S and the tabulated stage power (docs/model.md §2.6)."""

import numpy as np
import pytest

from hil.energy.losses import StagePower, model_p_power, model_s_power
from hil.leg.params import LUGRE_PLAUSIBLE, LUGRE_PRINTED

pytestmark = pytest.mark.compute  # nothing here is timed by the wall clock (tests/conftest.py)


def test_model_p_reference_values() -> None:
    p = model_p_power(0.02, friction=LUGRE_PLAUSIBLE)
    assert p.valve + p.pipe == pytest.approx(1.2473, abs=5e-5)
    assert p.friction == pytest.approx(1.6092, abs=5e-5)
    fast = model_p_power(0.1, friction=LUGRE_PLAUSIBLE)
    assert fast.valve + fast.pipe == pytest.approx(60.13, abs=5e-3)
    assert fast.friction == pytest.approx(24.0, abs=5e-3)


def test_printed_set_adds_no_viscous_bp_term() -> None:
    v = 0.02
    p = model_p_power(v, friction=LUGRE_PRINTED)
    f = LUGRE_PRINTED
    F_ss = f.F_c + (f.F_s - f.F_c) * np.exp(-((v / f.v_s) ** 2)) + f.sigma2 * v
    assert p.friction == pytest.approx(F_ss * v, rel=1e-12)


def test_model_s_reference_and_load() -> None:
    assert model_s_power(0.02) == pytest.approx(115.4, abs=0.05)
    assert model_s_power(0.02, F_L=100.0) == pytest.approx(115.43 - 2.0, abs=1e-9)


def test_stage_power_matches_exact_model() -> None:
    rng = np.random.default_rng(0)
    v = np.concatenate([rng.uniform(-0.25, 0.25, 20000), [0.0, 0.2, -0.2, 0.5, -1.0]]).reshape(-1, 5)
    for model in ("P", "S"):
        stage = StagePower(model)
        exact = stage.exact(v)
        assert stage(v).shape == v.shape
        assert np.all(np.abs(stage(v) - exact) <= 1e-3 + 1e-4 * np.abs(exact))
    stage_s = StagePower("S")
    F_L = rng.normal(0, 100, v.shape)
    np.testing.assert_allclose(stage_s(v, F_L), model_s_power(v, F_L), atol=1e-6)


def test_stage_power_rejects_bad_use() -> None:
    with pytest.raises(ValueError, match="odd grid"):
        StagePower(n=100)
    with pytest.raises(ValueError, match="only enters model S"):
        StagePower("P")(0.01, F_L=3.0)
    with pytest.raises(ValueError, match="'P' or 'S'"):
        StagePower("Q")  # type: ignore[arg-type]
