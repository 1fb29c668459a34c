"""The mismatch campaign (hil.sim.mismatch): the service, tuned for the nominal leg, on rigs whose leg differs.

Lockstep and deterministic: every case of the grid (each parameter alone at both ends of its range, four combined
corners, seeded random combinations) on the Table-8 line and on the gait tracks within 1 % of travel, stays
active and never sends an unvalidated command. RELIABILITY.md carries the table (python -m hil.sim.mismatch).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import replace
from typing import Any

import pytest

from firmware_sim.firmware import RELIEF_OVER_SUPPLY, FirmwareConfig, Rig
from firmware_sim.plant import PlantConfig
from hil.codec import CODEC, FirmwareStatus
from hil.leg.drive import joint_angle
from hil.leg.params import LEG
from hil.service import path_start
from hil.service.closed_loop import HOME_DISPLACEMENT
from hil.service.config import load_config
from hil.service.path_start import path_trim as search_path_trim
from hil.sim.mismatch import BOUND_PCT, RANGES, TRAJECTORIES, Case, cases, rig_leg, run_case

pytestmark = pytest.mark.compute  # nothing here is timed by the wall clock (tests/conftest.py)

CASES = cases()


@pytest.fixture(autouse=True, scope="module")
def one_trim_search_per_path() -> Iterator[None]:
    """The service plans its path (the acceleration trim's search, 44 % of a run's CPU) from the path and its own
    model, never from the rig it drives: every case on one trajectory has the same plan. So each distinct plan is
    searched once, by the service's own function, and handed to the other cases' controllers (about 55 s of CPU
    fewer for the campaign's 44 runs; the search is deterministic: a budget of rollouts, no clock)."""
    searched: dict[str, Any] = {}

    def path_trim_once(source: Any, net: Any, config: Any, leg: Any = LEG) -> Any:
        key = repr((source.trajectory.name, source.loop, len(source.samples), source.start_theta1, config, leg))
        if key not in searched:
            searched[key] = search_path_trim(source, net, config, leg)
        return searched[key]

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(path_start, "path_trim", path_trim_once)
        yield


def test_the_grid_covers_every_range_alone_and_combined() -> None:
    singles = {name for c in CASES if len(c.factors) == 1 for name in c.factors}
    assert singles == set(RANGES)
    combined = [c for c in CASES if len(c.factors) == len(RANGES)]
    assert len(combined) >= 8
    for c in combined:
        for name, value in c.factors.items():
            lo, hi = RANGES[name]
            assert lo <= value <= hi, (c.name, name, value)
    leg = rig_leg(A0=0.7, p_s=8e6, friction=2.0, B_p=0.5, masses=1.5, C_ip=5.0, nu=3.0)
    h = leg.hdu
    assert (h.A0, h.p_s, h.B_p, h.C_ip) == pytest.approx((0.7 * LEG.hdu.A0, 8e6, 1000.0, 5 * LEG.hdu.C_ip))
    assert leg.friction.F_c == 2 * LEG.friction.F_c and leg.friction.F_s == 2 * LEG.friction.F_s
    assert leg.masses.m == pytest.approx(tuple(1.5 * m for m in LEG.masses.m)) and leg.oil.nu == 3 * LEG.oil.nu
    assert h.p_max / h.p_s == LEG.hdu.p_max / LEG.hdu.p_s


@pytest.mark.parametrize("trajectory", TRAJECTORIES)
@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_tracking_survives_a_rig_that_differs(case: Case, trajectory: str) -> None:
    r = run_case(case, trajectory)
    assert r.state == "active" and r.fault is None, (r.state, r.fault)
    assert r.unvalidated == 0
    assert r.tracked_cycles > 300  # the run reached the path and followed it
    assert max(r.peak_pct) <= BOUND_PCT, r.peak_pct


def test_without_adaptation_the_same_rig_leaves_the_bound() -> None:
    """The campaign can fail: the nominal valve law on a 30 % smaller valve (issue 22's table: 3.8 / 4.4 %)."""
    base = load_config(None)
    base = replace(base, servo=replace(base.servo, adapt_rate=0.0, offset_rate=0.0))
    r = run_case(Case("A0 x0.7", {"A0": 0.7}), "table8", base=base)
    assert max(r.peak_pct) > 3 * BOUND_PCT, r.peak_pct


def _over_pressure(config: FirmwareConfig, plant: PlantConfig) -> tuple[float, bool]:
    rig = Rig(joint_angle(HOME_DISPLACEMENT + LEG.limits.L0), config, plant)
    rig.step_until(0.02)
    status = [CODEC.decode(m.arbitration_id, bytes(m.data)) for m in rig.frames_due(0.02)]
    flags = [f.fault_over_pressure for f in status if isinstance(f, FirmwareStatus)]
    assert flags
    return rig.relief_pressure, any(flags)


def test_the_relief_limit_follows_the_rigs_own_supply() -> None:
    # a 12 MPa rig is a valid rig: its relief sits above its own supply, and a leg at rest trips nothing
    relief, tripped = _over_pressure(FirmwareConfig(), PlantConfig(leg=rig_leg(p_s=12e6)))
    assert relief == pytest.approx(RELIEF_OVER_SUPPLY * 12e6) and not tripped
    assert _over_pressure(FirmwareConfig(), PlantConfig())[0] == pytest.approx(1.1e7)  # the nominal leg: as before
    # over-pressure stays testable: a relief set below the holding pressures trips at once
    relief, tripped = _over_pressure(FirmwareConfig(relief_pressure=2e6), PlantConfig())
    assert relief == 2e6 and tripped
    with pytest.raises(ValueError, match="relief pressure"):
        FirmwareConfig(relief_pressure=-1.0)
