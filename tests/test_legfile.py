"""The leg file (hil.leg.legfile): any subset of the leg's parameters, the rest nominal, every bad input one line."""

from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path

import pytest

from hil.leg.legfile import LegFileError, leg_from_mapping, leg_to_toml, load_leg, write_leg
from hil.leg.params import LEG, LUGRE_PRINTED, Leg

pytestmark = pytest.mark.compute

ISSUE_EXAMPLE = """
[hdu]
A0 = 2.4e-6
[friction]
F_c = 50.0
[oil]
nu = 6e-5
[masses]
m = [6.0, 2.4, 0.7]
"""


def _differing_leg() -> Leg:
    h = dataclasses.replace(LEG.hdu, A0=LEG.hdu.A0 * 0.7, p_s=8.5e6, C_ip=LEG.hdu.C_ip * 5, B_p=3100.0)
    hose = dataclasses.replace(LEG.lines.hose, length=3.25)
    return dataclasses.replace(
        LEG, hdu=h, friction=LUGRE_PRINTED, oil=dataclasses.replace(LEG.oil, nu=LEG.oil.nu * 2.7),
        masses=dataclasses.replace(LEG.masses, m=(6.1, 2.35, 0.66)),
        lines=dataclasses.replace(LEG.lines, hose=hose),
        limits=dataclasses.replace(LEG.limits, theta_max=(-0.1, -0.5, 1.6)))


def test_empty_file_is_nominal(tmp_path: Path) -> None:
    path = tmp_path / "leg.toml"
    path.write_text("# nothing changed\n")
    assert load_leg(path) == LEG
    assert load_leg(path).digest() == LEG.digest()


def test_the_issue_example_sets_those_fields_and_keeps_the_rest(tmp_path: Path) -> None:
    path = tmp_path / "leg.toml"
    path.write_text(ISSUE_EXAMPLE)
    leg = load_leg(path)
    assert leg.hdu.A0 == 2.4e-6 and leg.friction.F_c == 50.0 and leg.oil.nu == 6e-5
    assert leg.masses.m == (6.0, 2.4, 0.7)
    assert leg.hdu.p_s == LEG.hdu.p_s and leg.friction.F_s == LEG.friction.F_s and leg.geometry == LEG.geometry
    assert leg.digest() != LEG.digest()


def test_the_documented_example_loads_to_the_digest_its_header_gives() -> None:
    doc = (Path(__file__).resolve().parents[1] / "docs" / "leg-file.md").read_text()
    example = doc.split("```toml\n")[1].split("```")[0]
    leg = leg_from_mapping(tomllib.loads(example), "docs/leg-file.md")
    assert f"digest {leg.digest()};" in example.splitlines()[0]
    assert leg_from_mapping(tomllib.loads(leg_to_toml(leg))).digest() == leg.digest()
    assert "p_s = 9e+06" in leg_to_toml(leg)  # a round number is written short


def test_integers_are_numbers_and_give_the_same_digest_as_floats() -> None:
    as_ints = leg_from_mapping({"masses": {"m": [6, 2, 1]}, "hdu": {"p_s": 9000000}})
    as_floats = leg_from_mapping({"masses": {"m": [6.0, 2.0, 1.0]}, "hdu": {"p_s": 9.0e6}})
    assert as_ints.digest() == as_floats.digest()
    assert isinstance(as_ints.masses.m[0], float)


def test_round_trip_writes_only_what_differs_and_keeps_the_digest(tmp_path: Path) -> None:
    leg = _differing_leg()
    text = leg_to_toml(leg, comment="identified from run 7\nsecond line")
    assert leg.digest() in text.splitlines()[0]
    assert "# identified from run 7" in text and "# second line" in text
    data = tomllib.loads(text)
    assert set(data) == {"limits", "hdu", "friction", "oil", "masses", "lines"}
    assert set(data["hdu"]) == {"A0", "p_s", "C_ip", "B_p"}  # the nominal K_xv, A1, ... are not written
    assert set(data["lines"]) == {"hose"} and set(data["lines"]["hose"]) == {"length"}
    path = tmp_path / "out" / "leg.toml"
    path.parent.mkdir()
    write_leg(path, leg, comment="x")
    back = load_leg(path)
    assert back == leg and back.digest() == leg.digest()
    assert [p.name for p in path.parent.iterdir()] == ["leg.toml"]  # no temporary file left
    assert leg_to_toml(LEG).count("\n") == 1  # the nominal leg is its header alone


BAD = [
    ("[hdux]\nA0 = 1e-6\n", "[hdux]: unknown table; did you mean hdu?"),
    ("[hdu]\nA00 = 1e-6\n", "hdu.A00: unknown parameter; did you mean A0?"),
    ("[lines.hoze]\nd = 0.01\n", "lines.hoze: unknown pipe; did you mean hose?"),
    ("[lines.hose]\nD = 0.01\n", "lines.hose.D: unknown parameter"),
    ("[hdu]\nA0 = \"big\"\n", "hdu.A0 = 'big': expected a finite number"),
    ("[hdu]\nA0 = true\n", "hdu.A0 = True: expected a finite number"),
    ("[hdu]\nA0 = nan\n", "hdu.A0 = nan: expected a finite number"),
    ("[hdu]\nA0 = -3e-6\n", "hdu.A0 = -3e-06: expected a number > 0 m²"),
    ("[hdu]\nA1 = 0.0\n", "hdu.A1 = 0.0: expected a number > 0 m²"),
    ("[hdu]\nV_g1 = -1e-7\n", "hdu.V_g1 = -1e-07: expected a number > 0 m³"),
    ("[hdu]\np_s = 4e5\n", "hdu.p_s = 400000 Pa must be above the return pressure"),
    ("[hdu]\np_s = 1.3e7\n", "is above hdu.p_max"),
    ("[masses]\nm = [6.0, 0.0, 0.7]\n", "masses.m[1] = 0.0: expected a number > 0 kg"),
    ("[masses]\nm = [6.0, 2.4]\n", "masses.m = [6.0, 2.4]: expected a list of 3 numbers"),
    ("[masses]\nm = 6.0\n", "masses.m = 6.0: expected a list of 3 numbers"),
    ("[masses]\nc = [0.5, 1.5, 0.3]\n", "masses.c[1] = 1.5: expected a number in [0, 1]"),
    ("[friction]\nF_c = -1.0\n", "friction.F_c = -1.0: expected a number ≥ 0 N"),
    ("[friction]\nsigma0 = 0\n", "friction.sigma0 = 0: expected a number > 0 N/m"),
    ("[oil]\nnu = 0.0\n", "oil.nu = 0.0: expected a number > 0 m²/s"),
    ("[geometry]\nbeta = 65.0\n", "radians, not degrees"),
    ("[limits]\ntheta_min = [0.0, -2.0, 0.0]\ntheta_max = [-0.1, -0.5, 1.6]\n", "limits.theta_min[0]"),
    ("[limits]\nstroke = 0.12\n", "the hip HDU's levers geometry.OA = 0.085 m and geometry.OB = 0.245 m cannot"),
    ("[geometry]\nGD = 0.03\n", "the knee HDU's levers"),
    ("hdu = 3\n", "hdu = 3: expected a table of parameters"),
    ("[hdu\n", "TOML syntax error"),
]


@pytest.mark.parametrize(("text", "expected"), BAD, ids=[b[1][:30] for b in BAD])
def test_each_bad_input_is_one_line_naming_the_file_and_the_key(tmp_path: Path, text: str, expected: str) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(LegFileError) as err:
        load_leg(path)
    message = str(err.value)
    assert "\n" not in message
    assert message.startswith((f"{path}: ", f"leg file '{path}': "))
    assert expected in message


def test_values_that_are_allowed_alone_pass() -> None:
    leg = leg_from_mapping({"hdu": {"C_ip": 0.0, "K": 0.0, "p_0": 0.0, "V_d1": 1e-7}, "friction": {"F_c": 0.0}})
    assert leg.hdu.C_ip == 0.0 and leg.hdu.V_d1 == 1e-7


def test_a_missing_file_or_a_folder_says_so(tmp_path: Path) -> None:
    with pytest.raises(LegFileError, match="not found"):
        load_leg(tmp_path / "none.toml")
    with pytest.raises(LegFileError, match="is a folder"):
        load_leg(tmp_path)
    (tmp_path / "latin.toml").write_bytes(b"# \xe9\n")
    with pytest.raises(LegFileError, match="not UTF-8"):
        load_leg(tmp_path / "latin.toml")
