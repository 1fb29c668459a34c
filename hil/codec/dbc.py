"""Where the CAN database lives and how it is loaded; the node names it must declare."""

from functools import cache
from pathlib import Path

import cantools
from cantools.database.can import Database

DBC_PATH = Path(__file__).resolve().parents[2] / "dbc" / "eiknn_leg.dbc"

# The two nodes of the bus (BU_ in the DBC). A receiver accepts the frames whose receivers include its node.
CONTROLLER = "HIL_CTRL"
FIRMWARE = "HDU_FW"


class DatabaseError(RuntimeError):
    """The CAN database is missing or does not have the shape the codec relies on."""


def load_database(path: Path | str = DBC_PATH) -> Database:
    """Parse a DBC file (strict: overlapping signals or values that do not fit are errors)."""
    path = Path(path)
    if not path.is_file():
        raise DatabaseError(f"CAN database {path} not found; run from a checkout that has dbc/eiknn_leg.dbc")
    try:
        database = cantools.database.load_file(path, database_format="dbc", strict=True)
    except Exception as exc:  # cantools raises several unrelated types for a malformed file
        raise DatabaseError(f"CAN database {path} cannot be parsed: {exc}") from exc
    if not isinstance(database, Database):
        raise DatabaseError(f"{path} is not a CAN database")
    nodes = {node.name for node in database.nodes}
    missing = {CONTROLLER, FIRMWARE} - nodes
    if missing:
        raise DatabaseError(f"CAN database {path} lacks the node(s) {sorted(missing)}")
    return database


@cache
def default_database() -> Database:
    """The project's database, parsed once per process."""
    return load_database(DBC_PATH)
