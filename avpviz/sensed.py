"""Sensed logs: a car's own log, its columns mapped to roles and joined on one time grid.

A sensed log is what a car records with its own sensors: a gyroscope's yaw rate,
the speed, the steering (commanded or measured) and, where there is one, a
lateral speed, often in several files, each with its own clock (sample times)
and its own column names, units and signs. This module turns such files into
one frame on a uniform time grid, for :mod:`avpviz.fit`:

- :class:`RoleMap` / :func:`parse_map`: ``ROLE=COLUMN[:UNIT]`` (the CLI's
  ``--map``), roles :data:`ROLES`, units :data:`UNITS`; a leading ``-`` on the
  column flips its sign; ``time=SEC+NSEC`` adds a ROS stamp's seconds and
  nanoseconds columns. :func:`guess_maps` guesses a mapping from header names.
- :func:`join`: every mapped role is read from the file that has its column and
  put on a grid of ``rate`` Hz over the span all files share
  (:func:`pandas.merge_asof` finds each grid time's neighbouring samples). The
  steering is held (the last command stays in force until the next), measured
  quantities are interpolated linearly between their neighbours; a grid time
  further than :data:`MAX_GAP` from a sample of a role is left empty (NaN).
- :func:`simulate_sensed`: a small generator of sensed logs with known
  parameters, delay, noise, units and sign (for tests, benchmarks and the app's
  example), two files on separate clocks.

Only numpy and pandas are used here (and :mod:`avpviz.vehicle` for the generator).
"""

from __future__ import annotations

import dataclasses
import io
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from avpviz import vehicle
from avpviz.dataset import MAX_BYTES, _decode, _read_bytes
from avpviz.errors import AVPDataError

__all__ = [
    "MAX_GAP",
    "REQUIRED",
    "ROLES",
    "UNITS",
    "RoleMap",
    "SensedLog",
    "guess_maps",
    "join",
    "load_sensed",
    "parse_map",
    "read_table",
    "simulate_sensed",
]

#: Roles a column can play. ``lateral_speed`` is optional.
ROLES: tuple[str, ...] = ("time", "speed", "steering", "yaw_rate", "lateral_speed")

#: Roles every sensed log must map.
REQUIRED: tuple[str, ...] = ("time", "speed", "steering", "yaw_rate")

#: Units accepted per role; the first is the default (SI).
UNITS: dict[str, tuple[str, ...]] = {
    "time": ("s", "ms", "us", "ns"),
    "speed": ("m/s", "km/h"),
    "steering": ("rad", "deg"),
    "yaw_rate": ("rad/s", "deg/s"),
    "lateral_speed": ("m/s", "km/h"),
}

_FACTOR = {
    "s": 1.0,
    "ms": 1e-3,
    "us": 1e-6,
    "ns": 1e-9,
    "m/s": 1.0,
    "km/h": 1.0 / 3.6,
    "rad": 1.0,
    "deg": math.pi / 180.0,
    "rad/s": 1.0,
    "deg/s": math.pi / 180.0,
}

#: Column of the joined frame per role.
CANONICAL: dict[str, str] = {
    "time": "t",
    "speed": "v_x",
    "steering": "delta",
    "yaw_rate": "r",
    "lateral_speed": "v_y",
}

#: Longest stretch [s] between a grid time and a role's nearest sample still joined.
MAX_GAP: float = 0.5

#: Highest grid rate [Hz] and most grid rows accepted.
MAX_RATE: float = 1000.0
MAX_ROWS: int = 2_000_000

_ALIASES = {"yawrate": "yaw_rate", "yaw-rate": "yaw_rate", "lateral-speed": "lateral_speed"}


@dataclass(frozen=True)
class RoleMap:
    """Which column plays a role, in which unit and with which sign.

    Parameters
    ----------
    role : str
        One of :data:`ROLES`.
    column : str
        Column name in a file (for ``time``, the seconds column of a ROS stamp
        when ``ns_column`` is given).
    unit : str
        One of ``UNITS[role]``.
    sign : {1, -1}
        Factor applied to the column (-1 flips it).
    ns_column : str, optional
        ``time`` only: a nanoseconds column added to ``column`` (seconds).
    """

    role: str
    column: str
    unit: str
    sign: int = 1
    ns_column: str | None = None

    def __post_init__(self) -> None:
        if self.role not in ROLES:
            raise AVPDataError(f"unknown role {self.role!r}: the roles are {', '.join(ROLES)}")
        if not isinstance(self.column, str) or not self.column:
            raise AVPDataError(f"the {self.role} column name is empty")
        if self.unit not in UNITS[self.role]:
            raise AVPDataError(
                f"unit {self.unit!r} does not fit role {self.role} "
                f"(use one of {', '.join(UNITS[self.role])})"
            )
        if self.sign not in (1, -1):
            raise AVPDataError(f"sign must be 1 or -1, got {self.sign!r}")
        if self.ns_column is not None and self.role != "time":
            raise AVPDataError("only the time role takes a seconds+nanoseconds pair")
        if self.role == "time" and self.sign != 1:
            raise AVPDataError("the time column cannot be negated")

    @property
    def factor(self) -> float:
        """Factor from the column's values to SI units, sign included."""
        return self.sign * _FACTOR[self.unit]

    def describe(self) -> str:
        """``yaw_rate = -gz [deg/s]``."""
        col = self.column + (f" + {self.ns_column} [ns]" if self.ns_column else "")
        return f"{self.role} = {'-' if self.sign < 0 else ''}{col} [{self.unit}]"


def parse_map(spec: str) -> RoleMap:
    """Parse ``ROLE=COLUMN[:UNIT]`` (the CLI's ``--map``).

    A leading ``-`` on the column flips its sign (``yaw_rate=-gz``);
    ``time=SEC+NSEC`` reads a ROS stamp from a seconds and a nanoseconds column.
    ``yawrate``/``yaw-rate`` are accepted for ``yaw_rate``.

    Raises
    ------
    AVPDataError
        No ``=``, an unknown role, or a unit that does not fit the role.
    """
    if not isinstance(spec, str) or "=" not in spec:
        raise AVPDataError(f"--map wants ROLE=COLUMN[:UNIT], got {spec!r}")
    role, rest = (s.strip() for s in spec.split("=", 1))
    role = _ALIASES.get(role.lower(), role.lower())
    if role not in ROLES:
        raise AVPDataError(f"unknown role {role!r} in {spec!r}: the roles are {', '.join(ROLES)}")
    column, unit = rest, UNITS[role][0]
    if ":" in rest:
        head, tail = rest.rsplit(":", 1)
        if tail.strip() in _FACTOR:
            column, unit = head.strip(), tail.strip()
        elif tail.strip():
            raise AVPDataError(
                f"unknown unit {tail.strip()!r} in {spec!r} (for {role}: {', '.join(UNITS[role])})"
            )
    sign = 1
    if column.startswith("-") and len(column) > 1:
        sign, column = -1, column[1:]
    ns = None
    if role == "time" and "+" in column:
        column, ns = (s.strip() for s in column.split("+", 1))
    return RoleMap(role, column, unit, sign, ns)


# --------------------------------------------------------------------------- guesses

_GUESS = {
    "speed": ("v_x", "vx", "speed", "v", "velocity", "speed_cmd", "v_cmd", "forward_speed"),
    "steering": ("delta", "steering", "steer", "steering_angle", "steering_cmd", "delta_cmd"),
    "yaw_rate": ("r", "yaw_rate", "yawrate", "gz", "wz", "gyro_z", "omega_z", "w_z", "angular_z"),
    "lateral_speed": ("v_y", "vy", "lateral_speed"),
    "time": ("t", "time", "timestamp", "stamp", "time_s", "sec", "secs", "s", "%time"),
}


def _norm(name: str) -> str:
    """Header name without unit decorations: ``Yaw Rate [deg/s]`` -> ``yaw_rate``."""
    base = re.sub(r"[\(\[].*?[\)\]]", "", name.lower()).strip()
    base = re.sub(r"[\s\-\.]+", "_", base)
    return re.sub(r"_(deg|rad|dps|rps|kmh|kph|mps|deg_s|rad_s|ms|ns|s)$", "", base)


def _unit_guess(role: str, name: str) -> str:
    low = name.lower()
    if role in ("speed", "lateral_speed") and any(k in low for k in ("km/h", "kmh", "kph")):
        return "km/h"
    if role == "steering" and "deg" in low:
        return "deg"
    if role == "yaw_rate" and ("deg" in low or "dps" in low):
        return "deg/s"
    if role == "time":
        for unit in ("ms", "us", "ns"):
            if re.search(rf"(\b|_|\[|\(){unit}(\b|\]|\))", low):
                return unit
    return UNITS[role][0]


def guess_maps(tables: Sequence[tuple[str, Sequence[str]]]) -> list[RoleMap]:
    """Guess a mapping from header names (a starting point, shown to the user to check).

    Parameters
    ----------
    tables : sequence of (name, columns)
        Each file's name and its column names.

    Returns
    -------
    list of RoleMap
        One time map per file that has a time-like column (a ROS ``s``/``ns``
        pair when a file has both), and the first column matching each other
        role; roles with no match are left out.
    """
    maps: list[RoleMap] = []
    seen_time: set[str] = set()
    for _name, columns in tables:
        normed = {_norm(c): c for c in columns}
        if "s" in normed and "ns" in normed:
            key = f"{normed['s']}+{normed['ns']}"
            if key not in seen_time:
                maps.append(RoleMap("time", normed["s"], "s", 1, normed["ns"]))
                seen_time.add(key)
            continue
        for cand in _GUESS["time"]:
            if cand in normed and normed[cand] not in seen_time:
                col = normed[cand]
                maps.append(RoleMap("time", col, _unit_guess("time", col)))
                seen_time.add(col)
                break
    for role in ("speed", "steering", "yaw_rate", "lateral_speed"):
        found = None
        for cand in _GUESS[role]:
            for _name, columns in tables:
                normed = {_norm(c): c for c in columns}
                if cand in normed:
                    found = normed[cand]
                    break
            if found:
                break
        if found:
            maps.append(RoleMap(role, found, _unit_guess(role, found)))
    return maps


# --------------------------------------------------------------------------- reading


def read_table(source: Any, name: str | None = None, max_bytes: int = MAX_BYTES) -> pd.DataFrame:
    """One CSV file of a sensed log, its numeric columns as float.

    Parameters
    ----------
    source : path, bytes or binary file object
    name : str, optional
        Display name (default the file name).

    Returns
    -------
    pandas.DataFrame
        ``attrs["name"]`` holds the display name. Columns that are not numbers
        are kept as NaN (only mapped columns are checked later).

    Raises
    ------
    AVPDataError
        Missing, binary, empty or unparsable file.
    """
    data, name = _read_bytes(source, name, max_bytes)
    text = _decode(data, name, max_bytes)
    try:
        raw = pd.read_csv(io.StringIO(text), skipinitialspace=True)
    except (ValueError, pd.errors.ParserError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise AVPDataError(f"is not a readable CSV table ({first})", name) from None
    if raw.shape[0] < 2 or raw.shape[1] < 1:
        raise AVPDataError("has fewer than two rows of data", name)
    raw.columns = [str(c).strip() for c in raw.columns]
    frame = raw.apply(pd.to_numeric, errors="coerce").astype(float)
    frame.attrs["name"] = name
    return frame


# --------------------------------------------------------------------------- joining


@dataclass(frozen=True)
class SensedLog:
    """A sensed log on one uniform time grid.

    Attributes
    ----------
    frame : pandas.DataFrame
        ``t`` [s] from 0, ``v_x`` [m/s], ``delta`` [rad], ``r`` [rad/s] and,
        when mapped, ``v_y`` [m/s]; NaN where a role had no sample within
        :data:`MAX_GAP`.
    rate : float
        Grid rate [Hz].
    sources : dict
        Role -> ``"file: mapping"`` (where each role came from, as mapped).
    files : tuple of str
        The files' names.
    start : float
        The grid's first time on the files' clock [s].
    samples : dict
        The measured roles' own samples inside the grid's span: ``"r"`` (and
        ``"v_y"``) -> DataFrame ``t`` [s, on the grid's time], ``x`` [SI]. The
        fit compares predictions with these, not with the interpolated grid
        values (interpolating a 30 Hz gyroscope smooths away the fast dynamics).
    """

    frame: pd.DataFrame
    rate: float
    sources: dict[str, str]
    files: tuple[str, ...]
    start: float
    samples: dict[str, pd.DataFrame] = dataclasses.field(default_factory=dict)

    @property
    def duration(self) -> float:
        """Length of the grid [s]."""
        return float(self.frame["t"].iloc[-1]) if len(self.frame) else 0.0

    @property
    def has_lateral_speed(self) -> bool:
        """Whether a lateral speed was mapped (and has values)."""
        return "v_y" in self.frame and bool(self.frame["v_y"].notna().any())

    def describe(self) -> str:
        """One sentence: files, grid rate, span and where each role came from."""
        files = ", ".join(self.files)
        roles = "; ".join(self.sources[r] for r in ROLES if r in self.sources)
        return (
            f"{len(self.files)} file{'s' if len(self.files) != 1 else ''} ({files}) joined on "
            f"their timestamps onto a {self.rate:g} Hz grid over {self.duration:.1f} s "
            f"({len(self.frame):,} rows; steering held, measurements interpolated, compared at "
            f"their own samples): {roles}"
        )


def _time_of(table: pd.DataFrame, tmaps: Sequence[RoleMap], name: str) -> tuple[np.ndarray, str]:
    for tm in tmaps:
        if tm.column in table and (tm.ns_column is None or tm.ns_column in table):
            t = table[tm.column].to_numpy(float) * _FACTOR[tm.unit]
            if tm.ns_column is not None:
                t = t + table[tm.ns_column].to_numpy(float) * 1e-9
            return t, tm.describe()
    wanted = ", ".join(repr(tm.column) for tm in tmaps)
    raise AVPDataError(f"has none of the mapped time columns ({wanted})", name)


def _find(tables: Sequence[pd.DataFrame], rm: RoleMap) -> int:
    for i, table in enumerate(tables):
        if rm.column in table:
            return i
    cols = sorted({c for t in tables for c in t.columns})
    shown = ", ".join(cols[:12]) + (", ..." if len(cols) > 12 else "")
    raise AVPDataError(
        f"no file has the column {rm.column!r} mapped to {rm.role}; columns: {shown}"
    )


def _check_maps(maps: Sequence[RoleMap]) -> dict[str, RoleMap]:
    by_role: dict[str, RoleMap] = {}
    for rm in maps:
        if not isinstance(rm, RoleMap):
            raise AVPDataError(f"a mapping must be a RoleMap, got {type(rm).__name__}")
        if rm.role != "time":
            if rm.role in by_role:
                raise AVPDataError(f"role {rm.role} is mapped twice")
            by_role[rm.role] = rm
    missing = [r for r in REQUIRED if r != "time" and r not in by_role]
    if not any(rm.role == "time" for rm in maps):
        missing.insert(0, "time")
    if missing:
        raise AVPDataError(
            f"map the role{'s' if len(missing) > 1 else ''} {', '.join(missing)} "
            "(--map ROLE=COLUMN[:UNIT])"
        )
    return by_role


def _series(table: pd.DataFrame, t: np.ndarray, rm: RoleMap, name: str) -> pd.DataFrame:
    """One role's samples, time-sorted, finite, duplicates dropped."""
    x = table[rm.column].to_numpy(float) * rm.factor
    ok = np.isfinite(t) & np.isfinite(x)
    if ok.sum() < 2:
        raise AVPDataError(
            f"column {rm.column!r} ({rm.role}) has fewer than two numeric samples", name
        )
    if np.isinf(table[rm.column].to_numpy(float)).any():
        raise AVPDataError(f"column {rm.column!r} ({rm.role}) has an infinite value", name)
    s = pd.DataFrame({"ts": t[ok], "x": x[ok]}).sort_values("ts", kind="stable")
    return s.drop_duplicates("ts", keep="last").reset_index(drop=True)


def _on_grid(grid: np.ndarray, s: pd.DataFrame, hold: bool, half: float) -> np.ndarray:
    """Samples ``s`` (ts, x) on ``grid``: held or linearly interpolated.

    A held value changes at the grid time nearest to its sample (lookup at
    ``grid + half``), so the hold adds no mean delay.
    """
    g = pd.DataFrame({"ts": grid + half if hold else grid})
    back = pd.merge_asof(g, s.rename(columns={"ts": "t0", "x": "x0"}), left_on="ts",
                         right_on="t0", direction="backward")  # fmt: skip
    fwd = pd.merge_asof(g, s.rename(columns={"ts": "t1", "x": "x1"}), left_on="ts",
                        right_on="t1", direction="forward")  # fmt: skip
    t0, x0 = back["t0"].to_numpy(float), back["x0"].to_numpy(float)
    t1, x1 = fwd["t1"].to_numpy(float), fwd["x1"].to_numpy(float)
    if hold:
        out, gap = x0, grid + half - t0
    else:
        span = t1 - t0
        with np.errstate(invalid="ignore", divide="ignore"):
            w = np.where(span > 0, (grid - t0) / span, 0.0)
        out, gap = x0 + w * (x1 - x0), span
    out = np.where(np.isfinite(gap) & (gap <= MAX_GAP), out, np.nan)
    return out


def _check_rate(rate: object) -> float:
    try:
        rate = float(rate)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise AVPDataError(f"the grid rate must be a number [Hz], got {rate!r}") from None
    if not (math.isfinite(rate) and 0 < rate <= MAX_RATE):
        raise AVPDataError(
            f"the grid rate must be above 0 and at most {MAX_RATE:g} Hz, got {rate!r}"
        )
    return rate


def join(tables: Sequence[pd.DataFrame], maps: Sequence[RoleMap], rate: float = 100.0) -> SensedLog:
    """Join the mapped columns of one or more files onto one uniform time grid.

    Parameters
    ----------
    tables : sequence of pandas.DataFrame
        One per file (:func:`read_table`; ``attrs["name"]`` names it).
    maps : sequence of RoleMap
        At least the :data:`REQUIRED` roles. Several ``time`` maps may be given
        (files name their clocks differently): each file uses the first one it
        has. Each other role is read from the first file that has its column.
    rate : float, default 100
        Grid rate [Hz].

    Returns
    -------
    SensedLog

    Raises
    ------
    AVPDataError
        A role unmapped or mapped twice, a column no file has, a file holding a
        mapped column without a time column, too few samples, files whose times
        do not overlap, or a bad rate.
    """
    rate = _check_rate(rate)
    if not tables:
        raise AVPDataError("no files given")
    by_role = _check_maps(maps)
    tmaps = [rm for rm in maps if rm.role == "time"]
    names = [str(t.attrs.get("name", f"file {i + 1}")) for i, t in enumerate(tables)]
    series: dict[str, pd.DataFrame] = {}
    sources: dict[str, str] = {}
    time_used: dict[int, str] = {}
    for role, rm in by_role.items():
        i = _find(tables, rm)
        t, tdesc = _time_of(tables[i], tmaps, names[i])
        time_used[i] = tdesc
        series[role] = _series(tables[i], t, rm, names[i])
        sources[role] = f"{names[i]}: {rm.describe()}"
    sources["time"] = "; ".join(f"{names[i]}: {d}" for i, d in sorted(time_used.items()))
    lo = max(float(s["ts"].iloc[0]) for s in series.values())
    hi = min(float(s["ts"].iloc[-1]) for s in series.values())
    if not hi > lo:
        spans = ", ".join(
            f"{r} {s['ts'].iloc[0]:.6g}-{s['ts'].iloc[-1]:.6g} s" for r, s in series.items()
        )
        raise AVPDataError(
            f"the files' times do not overlap ({spans}): are they on the same clock and unit?"
        )
    n = int(math.floor((hi - lo) * rate)) + 1
    if n > MAX_ROWS:
        raise AVPDataError(
            f"{hi - lo:.0f} s at {rate:g} Hz is {n:,} rows, above {MAX_ROWS:,}: lower the rate"
        )
    if n < 10:
        raise AVPDataError(f"the files share only {hi - lo:.3g} s: too short to fit a model")
    grid = lo + np.arange(n) / rate
    out = {"t": grid - lo}
    samples = {}
    for role, s in series.items():
        out[CANONICAL[role]] = _on_grid(grid, s, hold=role == "steering", half=0.5 / rate)
        if role in ("yaw_rate", "lateral_speed"):
            inside = s[(s["ts"] >= lo) & (s["ts"] <= grid[-1])]
            samples[CANONICAL[role]] = pd.DataFrame(
                {"t": inside["ts"].to_numpy() - lo, "x": inside["x"].to_numpy()}
            )
    frame = pd.DataFrame(out)
    return SensedLog(
        frame=frame, rate=rate, sources=sources, files=tuple(names), start=lo, samples=samples
    )


def load_sensed(
    sources: Sequence[Any],
    maps: Sequence[RoleMap | str],
    rate: float = 100.0,
    names: Sequence[str] | None = None,
) -> SensedLog:
    """Read files and join them (:func:`read_table`, :func:`join`).

    ``maps`` may hold ``ROLE=COLUMN[:UNIT]`` strings (:func:`parse_map`).
    """
    if not sources:
        raise AVPDataError("no files given")
    names = list(names) if names is not None else [None] * len(sources)  # type: ignore[list-item]
    tables = [read_table(s, n) for s, n in zip(sources, names, strict=True)]
    parsed = [parse_map(m) if isinstance(m, str) else m for m in maps]
    return join(tables, parsed, rate=rate)


# --------------------------------------------------------------------------- generator


def _clock(duration: float, hz: float, jitter: float, rng: np.random.Generator) -> np.ndarray:
    """Sample times [s] at about ``hz`` with a relative jitter, from a random phase."""
    step = 1.0 / hz
    n = int(duration * hz) + 2
    dt = step * (1.0 + jitter * rng.uniform(-1.0, 1.0, n))
    t = rng.uniform(0.0, step) + np.cumsum(dt)
    return t[t < duration]


def _steering_profile(duration: float, rng: np.random.Generator, amplitude: float):
    """Piecewise-constant steering targets (random holds of 0.3-1.5 s)."""
    times = [0.0]
    while times[-1] < duration:
        times.append(times[-1] + rng.uniform(0.3, 1.5))
    values = rng.uniform(-amplitude, amplitude, len(times))
    values[rng.uniform(size=len(times)) < 0.2] = 0.0  # some straight stretches
    return np.asarray(times), values


def simulate_sensed(
    params: vehicle.VehicleParams = vehicle.QCAR_PHYSICAL,
    duration: float = 180.0,
    delay: float = 0.12,
    seed: int = 0,
    yaw_hz: float = 30.0,
    cmd_hz: float = 33.0,
    noise: float = 0.03,
    yaw_unit: str = "rad/s",
    yaw_sign: int = 1,
    steer_amplitude: float = 0.35,
    epoch: float = 1.7e9,
    steer_gain: float = 1.0,
    steer_offset: float = 0.0,
) -> dict[str, pd.DataFrame]:
    """A simulated sensed log with known parameters: two files on separate clocks.

    The car (textbook model, ``params``) is integrated at 1 kHz (exact
    zero-order hold, :func:`avpviz.vehicle.free_run`); the steering command
    (random holds, :math:`\\pm` ``steer_amplitude`` rad) acts ``delay`` seconds
    late; the speed follows ``1.6 + 0.7 sin(2 pi t / 40)`` m/s (commanded speed
    = actual speed). Files (each clock with a random phase and a 10 % jitter):

    ``"commands.csv"``
        ``stamp`` [s] at about ``cmd_hz``, ``speed`` [m/s], ``steering`` [rad].
    ``"imu.csv"``
        ``stamp`` [s] at about ``yaw_hz``, ``gz``: the yaw rate plus Gaussian
        noise of ``noise`` rad/s, times ``yaw_sign``, in ``yaw_unit``.

    Parameters
    ----------
    params : VehicleParams
        Truth.
    duration : float
        Length [s].
    delay : float
        Command delay [s].
    seed : int
        Seed of every random draw.
    yaw_hz, cmd_hz : float
        Approximate sample rates [Hz].
    noise : float
        Yaw-rate noise standard deviation [rad/s].
    yaw_unit : {"rad/s", "deg/s"}
    yaw_sign : {1, -1}
    steer_amplitude : float
        Largest steering command [rad].
    epoch : float
        Clock value at the start [s] (ROS-like absolute times).
    steer_gain, steer_offset : float
        The wheels turn ``steer_gain * command + steer_offset`` [rad] (a servo's
        scale and trim); the file logs the command.

    Returns
    -------
    dict
        File name -> DataFrame (write each with ``to_csv(index=False)``).
    """
    if yaw_unit not in UNITS["yaw_rate"] or yaw_sign not in (1, -1):
        raise AVPDataError(f"yaw_unit must be one of {UNITS['yaw_rate']} and yaw_sign +/-1")
    if not (duration > 1 and delay >= 0 and noise >= 0 and yaw_hz > 0 and cmd_hz > 0):
        raise AVPDataError("duration > 1 s, delay >= 0, noise >= 0 and positive rates needed")
    rng = np.random.default_rng(seed)
    knots, targets = _steering_profile(duration, rng, steer_amplitude)
    t_cmd = _clock(duration, cmd_hz, 0.1, rng)
    t_imu = _clock(duration, yaw_hz, 0.1, rng)

    def speed(t):
        return 1.6 + 0.7 * np.sin(2 * np.pi * t / 40.0)

    cmd = targets[np.searchsorted(knots, t_cmd, side="right") - 1]
    fine = np.arange(0.0, duration, 1e-3)
    # Actuated steering: the last command sent before t - delay (0 before the first).
    k = np.searchsorted(t_cmd, fine - delay, side="right") - 1
    delta = steer_gain * np.where(k >= 0, cmd[np.clip(k, 0, None)], 0.0) + steer_offset
    v = speed(fine)
    _, r = vehicle.free_run(fine, v, delta, params, convention="textbook")
    r_imu = np.interp(t_imu, fine, r) + noise * rng.standard_normal(t_imu.size)
    gz = yaw_sign * r_imu / _FACTOR[yaw_unit]
    return {
        "commands.csv": pd.DataFrame(
            {"stamp": epoch + t_cmd, "speed": speed(t_cmd), "steering": cmd}
        ),
        "imu.csv": pd.DataFrame({"stamp": epoch + t_imu, "gz": gz}),
    }
