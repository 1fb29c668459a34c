"""The ``--leg FILE`` option of the commands (``hil dp``, ``policy``, ``train``, ``evaluate``; ``hil demo``'s
``--rig-leg`` and ``--model-leg``): a leg file (:mod:`hil.leg.legfile`) read before anything runs, a bad one one line
and exit status 2."""

from __future__ import annotations

import argparse
from pathlib import Path

from hil.cli import UsageError
from hil.leg.legfile import LegFileError, load_leg
from hil.leg.params import LEG, Leg


def add_leg_option(parser: argparse.ArgumentParser, flag: str = "--leg", what: str = "the leg to compute on") -> None:
    parser.add_argument(flag, type=Path, default=None, metavar="FILE",
                        help=f"{what}: a leg file, TOML (docs/leg-file.md; default: the nominal leg)")


def leg_of(path: Path | None, flag: str = "--leg") -> Leg:
    """The leg a leg file option names (None: the nominal leg); raises UsageError with the file's one line."""
    if path is None:
        return LEG
    try:
        return load_leg(path)
    except LegFileError as exc:
        raise UsageError(f"{flag}: {exc}") from None


def leg_provenance(path: Path | None, leg: Leg) -> dict[str, str | None]:
    """What a model file's provenance says of the leg it was trained on (the digest is also its params_digest)."""
    return {"digest": leg.digest(), "file": None if path is None else str(path)}
