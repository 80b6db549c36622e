"""Canonical column names, units and the header aliases that map onto them.

Three spellings of the same log are read: the real AVP CSV header (with units,
e.g. ``LongitudinalSpeed (m/s)``), the paper's Table I feature names
(``Longitudinal Speed``) and the canonical snake_case names used throughout
the library. All map to the canonical names below, in SI units.
"""

from __future__ import annotations

import re
from dataclasses import dataclass


@dataclass(frozen=True)
class Column:
    """One canonical column."""

    name: str
    unit: str
    description: str
    real_header: str | None  # header in the released AVP CSV files
    paper_name: str | None  # name in the paper's Table I


COLUMNS: tuple[Column, ...] = (
    Column("t", "s", "Timestamp", "Timestamp (s)", "Timestamp"),
    Column("armed", "-", "Arm/disarm flag (1 armed)", "ArmDisarm", "Arm/Disarm"),
    Column("v_des", "m/s", "Desired speed", "DesiredSpeed (m/s)", "Desired Speed"),
    Column("v_x", "m/s", "Longitudinal speed", "LongitudinalSpeed (m/s)", "Longitudinal Speed"),
    Column("v_y", "m/s", "Lateral speed", "LateralSpeed (m/s)", "Lateral Speed"),
    Column("v", "m/s", "Measured speed", "MeasuredSpeed (m/s)", "Measured Speed"),
    Column(
        "d_obs",
        "m",
        "Obstacle distance (depth camera)",
        "ObstacleDistance (m)",
        "Obstacle Distance",
    ),
    Column("delta", "rad", "Steering angle", "Steering (rad)", "Steering Angle"),
    Column("v_cmd", "m/s", "Commanded speed", "SystemCmdSpeed (m/s)", None),
    Column("delta_cmd", "rad", "Commanded steering", "SystemCmdSteering (rad)", None),
    Column("psi", "rad", "Yaw angle", "YawAngle (rad)", "Yaw Angle"),
    Column("r", "rad/s", "Yaw rate", "YawRate (rad/s)", "Yaw Rate"),
    Column("throttle", "%", "Throttle", "Throttle (%)", "Throttle"),
    Column("label", "-", "Class label (0 normal, 1 attack)", "DataType", None),
)

#: Extra columns the simulator writes (real files lack them).
SIM_COLUMNS: tuple[Column, ...] = (
    Column("laser", "-", "Laser on (per-row ground truth, 0/1)", "laser", None),
    Column("v_y_true", "m/s", "True lateral velocity (simulator state)", "v_y_true", None),
    Column("r_true", "rad/s", "True yaw rate (simulator state)", "r_true", None),
)

CANONICAL: tuple[str, ...] = tuple(c.name for c in COLUMNS)
UNITS: dict[str, str] = {c.name: c.unit for c in COLUMNS + SIM_COLUMNS}

#: Columns every loaded log must have: the paper's Table I features.
REQUIRED: tuple[str, ...] = tuple(c.name for c in COLUMNS if c.paper_name is not None)

#: Derived by the loader, never read from a file.
DERIVED: tuple[str, ...] = ("run", "subset")

#: The real CSV header, in file order (what the simulator writes too).
REAL_HEADER: tuple[str, ...] = tuple(str(c.real_header) for c in COLUMNS)  # all set for COLUMNS


def _key(header: str) -> str:
    """Normalise a header for matching: lower case, no units, no punctuation."""
    header = re.sub(r"\(.*?\)", "", header)  # drop "(m/s)"
    return re.sub(r"[^a-z0-9]", "", header.lower())


def _build_aliases() -> dict[str, str]:
    aliases: dict[str, str] = {}
    for col in COLUMNS + SIM_COLUMNS:
        for spelling in (col.name, col.real_header, col.paper_name):
            if spelling:
                aliases[_key(spelling)] = col.name
    # Spellings seen in the wild or natural to type.
    extra = {
        "timestamp": "t",
        "time": "t",
        "armdisarm": "armed",
        "steering": "delta",
        "obstacledistance": "d_obs",
        "datatype": "label",
        "systemcmdspeed": "v_cmd",
        "systemcmdsteering": "delta_cmd",
    }
    aliases.update(extra)
    return aliases


ALIASES: dict[str, str] = _build_aliases()


def canonical_name(header: str) -> str | None:
    """Canonical name for a file header, or None when it is not known.

    Parameters
    ----------
    header : str
        A column header as written in a file (real, Table I or canonical).

    Returns
    -------
    str or None
    """
    return ALIASES.get(_key(header))
