"""The paper-form DP (docs/model.md §3.4): feasible on the example, and between the lattice optimum and the
baselines."""

from __future__ import annotations

import numpy as np
import pytest

from hil.dp.paper import solve_paper
from hil.energy.losses import trajectory_energy
from hil.leg.params import LEG
from hil.trajectory import table8_line

pytestmark = pytest.mark.compute  # nothing here is timed by the wall clock (tests/conftest.py)


@pytest.mark.slow
def test_paper_form_on_the_example_line():
    line = table8_line("S1T1")
    result = solve_paper(line)
    assert result.feasible and result.reason == ""
    joint = result.joint_trajectory(line)
    assert joint.feasible
    energy = trajectory_energy(joint.t, joint.theta).E_P
    # docs/model.md §5.6 measured 7.972 J; this reading gives 8.30 J (see the report): above the lattice optimum
    # (7.898 J at N_θ = 1024) and well below the geometric method (9.981 J)
    assert 7.9 < energy < 8.5
    assert np.all(np.abs(np.diff(result.theta1_dot)) <= 3.0 * (result.t[1] - result.t[0]) + 1e-12)
    assert np.all(np.abs(result.theta1_dot) <= 1.2 + 1e-9)
    assert np.max(joint.foot_error(line)) < 1e-9
    assert LEG.limits.v_max >= np.max(joint.peak_hdu_rates()[0])
