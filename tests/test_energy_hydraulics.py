"""Model P hydraulic losses against docs/model.md §2.6 reference values."""

import numpy as np
import pytest

from hil.energy.hydraulics import (
    along_pressure_drop,
    chamber_flows,
    flow_paths,
    hydraulic_loss_power,
    reynolds_number,
)
from hil.leg.params import LEG, Oil, Pipe

pytestmark = pytest.mark.compute  # nothing here is timed by the wall clock (tests/conftest.py)


def test_one_hdu_at_20_mm_per_s_matches_reference() -> None:
    paths = flow_paths(0.02)
    assert paths.q_in * 60e3 == pytest.approx(0.716, abs=5e-4)  # L/min
    assert paths.dp_valve_in == pytest.approx(17.9e3, abs=50)
    assert paths.dp_hose_in == pytest.approx(50.9e3, abs=50)
    assert paths.dp_passage_in == pytest.approx(5.0e3, abs=50)
    valve, pipe = hydraulic_loss_power(0.02)
    assert valve + pipe == pytest.approx(1.2473, abs=5e-5)
    assert valve == pytest.approx(0.2768, abs=5e-5)


def test_power_at_max_speed_and_symmetry() -> None:
    v = np.array([0.1, -0.1, 0.037, -0.037])
    valve, pipe = hydraulic_loss_power(v)
    total = valve + pipe
    assert total[0] == pytest.approx(60.13, abs=5e-3)
    np.testing.assert_allclose(total[1::2], total[0::2], rtol=1e-12)


def test_area_asymmetry_of_flows() -> None:
    q_in, q_out = chamber_flows(np.array([0.05, -0.05, 0.0]))
    hdu = LEG.hdu
    np.testing.assert_allclose(q_in, [hdu.A1 * 0.05, hdu.A2 * 0.05, 0.0])
    np.testing.assert_allclose(q_out, [hdu.A2 * 0.05, hdu.A1 * 0.05, 0.0])


def test_flow_is_laminar_at_max_speed() -> None:
    q_max = LEG.hdu.A1 * LEG.limits.v_max
    for pipe in (LEG.lines.hose, LEG.lines.passage1, LEG.lines.passage2):
        assert reynolds_number(q_max, pipe) < 500


def test_turbulent_branch_uses_blasius() -> None:
    pipe, oil = Pipe(d=0.01, length=1.0, zeta=0.0, lam_C=64.0), Oil()
    q = 3000.0 * pipe.area * oil.nu / pipe.d  # Re = 3000
    re = reynolds_number(q, pipe, oil)
    assert re == pytest.approx(3000.0)
    expected = 0.3164 * re**-0.25 * (pipe.length / pipe.d) * oil.rho * q**2 / (2 * pipe.area**2)
    assert along_pressure_drop(q, pipe, oil) == pytest.approx(expected, rel=1e-12)
    laminar_q = q / 2.0
    expected_lam = 64.0 / (re / 2.0) * (pipe.length / pipe.d) * oil.rho * laminar_q**2 / (2 * pipe.area**2)
    assert along_pressure_drop(laminar_q, pipe, oil) == pytest.approx(expected_lam, rel=1e-12)
