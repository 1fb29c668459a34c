"""The least-power rate law (hil/baselines/least_power.py): its rate is the least model-P power of every hip rate,
and on the Table-8 lines it keeps the limits and, from the DP's start, spends what the DP does."""

import numpy as np
import pytest

from hil.baselines.least_power import least_power, least_power_rates
from hil.energy.losses import StagePower
from hil.leg import kinematics
from hil.leg.drive import hdu_displacement
from hil.offline.evaluate import EvaluateSettings, evaluate, score
from hil.trajectory import random_set, table8_line

pytestmark = pytest.mark.compute  # nothing here is timed by the wall clock (tests/conftest.py)


def _power_of_rates(theta, V, rates, h=1e-6):
    """Σ P(ṡ_i) for each hip rate, ṡ by finite differences of IK case 1 (not the kernel's Jacobian terms)."""
    X = kinematics.foot_position(theta)
    s0 = hdu_displacement(theta)
    pose = kinematics.ik_hip(np.broadcast_to(X + h * V, (len(rates), 2)), theta[0] + h * rates)
    return StagePower().exact((hdu_displacement(pose) - s0) / h).sum(axis=1)


def test_the_least_power_rate_has_the_least_power_of_every_hip_rate():
    rng = np.random.default_rng(3)
    foot = random_set(7, 1)[0]
    samples = rng.choice(len(foot), 12, replace=False)
    X, V = foot.X[samples], foot.velocity(foot.t[samples]) + rng.normal(0.0, 0.05, (12, 2))
    lo, hi = kinematics.hip_band(X)
    theta = kinematics.ik_hip(X, lo + rng.uniform(0.1, 0.9, 12) * (hi - lo))
    rates = least_power_rates(theta, V)
    grid = np.linspace(-3.0, 3.0, 6001)
    for n in range(12):
        at_rate = _power_of_rates(theta[n], V[n], np.array([rates[n]]))[0]
        best = _power_of_rates(theta[n], V[n], grid).min()
        assert at_rate <= best * (1 + 1e-3) + 1e-9, (n, rates[n], at_rate, best)
        assert at_rate < _power_of_rates(theta[n], V[n], np.array([0.0]))[0] or abs(rates[n]) < 1e-3


@pytest.mark.parametrize("name", ["S1T2", "S1T3"])
def test_on_table8_lines_it_keeps_the_limits_and_spends_less_than_dls(name):
    ev = evaluate(table8_line(name), None, EvaluateSettings(methods=("least_power", "dls")))
    law, dls = ev.runs["least_power"].score, ev.runs["dls"].score
    assert law.within_limits and law.velocity_within and law.acceleration_within and not law.reason
    assert law.energy_J["model_P"] < dls.energy_J["model_P"]


def test_from_the_dps_start_it_spends_what_the_dp_does_on_a_line():
    # the lines' optimum is local: given the DP's free start, the instantaneous law needs no foresight there
    foot = table8_line("S2T3")
    dp = evaluate(foot, None, EvaluateSettings(methods=("dp",))).runs["dp"]
    law = score("least_power", foot, least_power(foot, dp.joint.theta[0])).score
    assert law.within_limits and law.velocity_within and law.acceleration_within
    assert law.energy_J["model_P"] < 1.01 * dp.score.energy_J["model_P"]
