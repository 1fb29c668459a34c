"""hil identify: the rig's leg from its MCAP logs (hil.identify), on a simulated rig whose leg differs from nominal,
with the nominal service driving the excite path in lockstep; its bad input; the identifiability rules."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from hil import cli
from hil.identify.heldout import RELATIVE_TOLERANCE, TEST_SEEDS, draw_rig_leg, excite_log, truth_of
from hil.identify.lsq import fit
from hil.leg.legfile import load_leg
from hil.leg.params import LEG
from hil.service.mcap_log import LogSettings, McapLogger, is_finished

pytestmark = pytest.mark.compute  # lockstep and fitting: nothing here is timed by the wall clock

# seed 1's rig with thicker oil: its draw has ν 0.57 times nominal, whose lines' drop a 30 s log does not resolve (ν's
# interval ±29 %: left nominal, as it should be); at 2.5 times nominal ν is identified, and that is what is tested
_DRAWN = draw_rig_leg(TEST_SEEDS[0])
RIG = replace(_DRAWN, oil=replace(_DRAWN.oil, nu=2.5 * LEG.oil.nu))
EXCITE_S = 30.0  # at heldout's 200 Hz: ν needs it (at 100 Hz the flow balance reads ν 6-11 % high)


@pytest.fixture(scope="module")
def rig_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    run = excite_log(RIG, tmp_path_factory.mktemp("rig"), EXCITE_S)
    assert run["state"] == "active", run  # the nominal service on this rig: no fault
    return Path(run["mcap"])


def _identify(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str, str]:
    code = cli.main(["identify", *args])
    out = capsys.readouterr()
    return code, out.out, out.err


def test_the_identified_parameters_are_the_rigs_within_10_percent_or_their_interval(
        rig_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:  # fmt: skip
    out = tmp_path / "leg.toml"
    code, stdout, _ = _identify(capsys, str(rig_log), "--out", str(out), "--json")
    assert code == 0
    report = json.loads(stdout)
    estimates = report["estimates"]
    identified = [name for name, e in estimates.items() if e["identified"]]
    # ν too: the lines' laminar drop in series with the valve's edges makes the flows depend on it
    assert set(identified) == {"A0", "p_s", "C_ip", "nu", "m1", "m2", "m3", "F_c", "F_s", "B_p"}
    assert report["not_identified"] == []
    for name in identified:
        e, truth = estimates[name], truth_of(name, RIG)
        lo, hi = e["ci95"]
        assert abs(e["value"] - truth) <= RELATIVE_TOLERANCE * truth or lo <= truth <= hi, (name, e, truth)
        # the rig differs from nominal by more than the estimate from the rig
        if abs(truth / e["nominal"] - 1) > 0.15:
            assert abs(e["value"] - truth) < abs(e["nominal"] - truth), name
    # the leg file reads back as the identified leg: those values, the rest nominal
    leg = load_leg(out)
    assert leg.digest() == report["digest"]
    assert (leg.hdu.A0, leg.masses.m[2], leg.oil.nu) == (estimates["A0"]["value"], estimates["m3"]["value"],
                                                          estimates["nu"]["value"])  # fmt: skip
    assert leg.oil.rho == LEG.oil.rho and leg.geometry == LEG.geometry


def test_a_crashed_log_is_identified_from_its_complete_chunks(rig_log: Path, tmp_path: Path,
                                                               capsys: pytest.CaptureFixture[str]) -> None:
    torn = tmp_path / "torn.mcap"
    shutil.copy(rig_log, torn)
    with open(torn, "r+b") as f:  # a crash: the open chunk and the summary lost
        f.truncate(rig_log.stat().st_size * 7 // 10)
    assert not is_finished(torn)
    code, stdout, _ = _identify(capsys, str(torn), "--out", str(tmp_path / "leg.toml"))
    assert code == 0 and "A0" in stdout and "wrote" in stdout
    identified = load_leg(tmp_path / "leg.toml")
    assert abs(identified.hdu.A0 / RIG.hdu.A0 - 1) < RELATIVE_TOLERANCE


def _synthetic_log(folder: Path, cycles: int, pressures: bool) -> Path:
    """A real MCAP of the service's channels: the rig at rest, commanding zero."""
    logger = McapLogger(LogSettings(dir=folder, fsync=False), run_id="synthetic")
    logger.start()
    for k in range(cycles):
        p = [5e6, 5e6, 5e6] if pressures else [None, None, None]
        logger.submit("/state", k * 10_000_000, {"cycle": k, "t": k * 0.01, "s_meas": [0.035] * 3,
                                                 "s_filt": [0.035] * 3, "v_filt": [0.0] * 3, "p1": p, "p2": p})
        logger.submit("/command", k * 10_000_000, {"cycle": k, "t": k * 0.01, "u": [0.0] * 3, "enabled": True})
    assert logger.stop()
    [path] = logger.stats().files
    return path


@pytest.mark.parametrize("case, message", [
    ("not_mcap", "not an MCAP file"),
    ("no_pressures", "no chamber pressures"),
    ("too_short", "too short to identify anything"),
    ("missing", "no such file"),
])  # fmt: skip
def test_bad_input_is_one_line_exit_2_and_nothing_written(case: str, message: str, tmp_path: Path,
                                                          capsys: pytest.CaptureFixture[str]) -> None:
    if case == "not_mcap":
        log = tmp_path / "log.mcap"
        log.write_text("t,x,y\n0,0.1,-0.6\n")
    elif case == "no_pressures":
        log = _synthetic_log(tmp_path, 2000, pressures=False)
    elif case == "too_short":
        log = _synthetic_log(tmp_path, 200, pressures=True)
    else:
        log = tmp_path / "missing.mcap"
    out = tmp_path / "leg.toml"
    code, stdout, stderr = _identify(capsys, str(log), "--out", str(out))
    assert code == 2 and stdout == ""
    assert stderr.count("\n") == 1 and message in stderr and stderr.startswith("hil identify: error:")
    assert not out.exists()


def test_parameters_the_data_cannot_separate_are_left_nominal() -> None:
    """y = a·b·x + c·z with z ≡ 0 in the data: a and b enter only as their product (correlation −1), c not at all;
    one of a, b and c are fixed at nominal, the other carries the product."""
    rng = np.random.default_rng(0)
    x = rng.uniform(1.0, 2.0, 400)
    y = 1.5 * x + rng.normal(0.0, 0.01, 400)
    nominal = (1.0, 1.0, 3.0)
    result = fit(lambda th: (th[0] * th[1] * x + 0.0 * th[2]) - y, ["a", "b", "c"], ["", "", ""], nominal)
    a, b, c = result.estimates
    assert not c.identified and c.value == 3.0 and "do not determine" in c.reason
    assert [a.identified, b.identified].count(True) == 1
    kept = a if a.identified else b
    dropped = b if a.identified else a
    assert "cannot separate" in dropped.reason and dropped.value == 1.0
    assert kept.value == pytest.approx(1.5, rel=1e-3) and kept.interval[0] < 1.5 < kept.interval[1]


def test_a_parameter_left_nominal_for_its_wide_interval_widens_its_neighbours() -> None:
    """y = a·x + b·(x + δ) with δ at the noise level: b's interval is far too wide, so it is left nominal, and what
    it may be off by moves a one to one: a's interval widens with it and a is left nominal too (not fitted to carry
    b's share with a narrow interval)."""
    rng = np.random.default_rng(1)
    x = rng.uniform(1.0, 2.0, 400)
    x2 = x + rng.normal(0.0, 1e-3, 400)
    y = 1.3 * x + 0.7 * x2 + rng.normal(0.0, 0.01, 400)
    a, b = fit(lambda th: th[0] * x + th[1] * x2 - y, ["a", "b"], ["", ""], (1.0, 1.0)).estimates
    assert not a.identified and not b.identified
    assert all("do not determine" in e.reason for e in (a, b)) and (a.value, b.value) == (1.0, 1.0)
    # with the second regressor well apart, both are fitted, inside their intervals
    x2 = rng.uniform(1.0, 2.0, 400)
    y = 1.3 * x + 0.7 * x2 + rng.normal(0.0, 0.01, 400)
    a, b = fit(lambda th: th[0] * x + th[1] * x2 - y, ["a", "b"], ["", ""], (1.0, 1.0)).estimates
    assert a.identified and b.identified
    assert a.interval[0] < 1.3 < a.interval[1] and b.interval[0] < 0.7 < b.interval[1]
