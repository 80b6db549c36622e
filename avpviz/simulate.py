"""Closed-loop simulator of the QCar testbed, writing logs in the AVP format.

The real AVP-Dataset cannot be shipped (no licence), so the bundled default
dataset comes from this simulator. Its attack subsets are calibrated to the
two real attack files (see ``data/DATA.md`` for the measured comparison);
its normal subset's scenario mix is an assumption (:data:`NORMAL_MIXES`).

- **Log clock.** Rows at about 600 Hz with the real step mix (1.0, 1.6, 1.7,
  2.0 ms); many runs per file separated by gaps of 9-21 s; the parked attack
  is one continuous log with 1.6 / 1.7 ms steps, like its real file.
- **Perception-gated speed command** (read off the real log, where
  ``SystemCmdSpeed`` is 0 exactly when ``ObstacleDistance`` is 0): a ramp
  ``v_ramp = min(v_set, v_0 + a_ramp t)`` that is passed on only while the
  depth camera holds a valid reading, ``v_cmd = v_ramp [d_obs > 0]``; the
  desired speed slows in curves, ``v_des = v_cmd (1 - 1.414 |delta_cmd|^1.5)``.
  A reading of 0 (obstacle nearer than the camera's minimum range, nothing in
  range, or a blinded camera) therefore brakes the car to a stop.
- **Longitudinal.** Throttle ``u = kp e + kff v_des + ki int e``,
  ``e = v_des - v``, clipped, the integrator reset when the command drops; a
  motor with first-order lag, ``da/dt = (K u - a) / tau``;
  ``dv/dt = a - c v - a_roll sign(v)`` with a breakaway dead band at rest.
- **Lateral.** Steering command from a line follower (track curvature plus
  jitter), updated every ~8.4 ms and clipped at +/-0.5 rad; a servo with rate
  limit and lag gives the road-wheel angle; the true states ``v_y_true``,
  ``r_true`` follow the textbook dynamic bicycle model
  (:func:`avpviz.vehicle.state_space`, :data:`avpviz.vehicle.QCAR_PHYSICAL`),
  discretised exactly (zero-order hold), with the kinematic model below
  ``SimConfig.kinematic_below``.
- **Sensors.** The logged speed is the encoder's through a first-order
  filter (never exactly 0, as in the real file); a depth camera at ~100 Hz
  reads the scene depth with noise inside its valid window (0.95-2.45 m) and
  0 outside it; signals held between updates in the 600 Hz log.
- **Released-data conventions.** ``LateralSpeed = |v_x tan(delta)|``,
  ``YawAngle = atan(v_x tan(delta))``, ``YawRate = 602.41 diff(YawAngle)``
  across the whole file, first row 0, written with 9 significant digits
  (the other columns with 6), as in the real files.
- **Attack.** Laser blinding of the depth camera: log-normal blinded and
  clear stretches (frames read 0 or empty, or short while clear), whose
  strength wanders; on a driving car (``attack1``: cruise, obstacle braking,
  following) a blinded stretch is a flicker of a few frames or a dark
  spell of about a second (likelier while the attack is strong), and on a
  car at rest the aim holds (most clear stretches are skipped), so a
  blinded car stays stopped and lurches forward on the rare valid frame. ``attack2`` is a
  parked, disarmed car (``ArmDisarm`` 0, :class:`ParkedConfig`), like the
  paper's subset 3.

The closed loop is a Python loop over rows; the parked car is vectorised.
One seed gives the same rows (and the same file bytes).
"""

from __future__ import annotations

import bisect
import gzip
import io
import math
import os
from collections.abc import Iterator
from dataclasses import dataclass, field, fields
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from avpviz import schema, vehicle
from avpviz.errors import AVPDataError

__all__ = [
    "DEFAULT_ROWS",
    "DEFAULT_SEED",
    "FILE_NAMES",
    "KINDS",
    "NORMAL_MIXES",
    "SIM_VERSION",
    "CameraConfig",
    "ClockConfig",
    "DriveConfig",
    "LaserConfig",
    "ParkedConfig",
    "SceneConfig",
    "SimConfig",
    "SteeringConfig",
    "derived_columns",
    "simulate_dataset",
    "simulate_subset",
    "write_dataset",
]

#: Version of the simulator; changes whenever the same seed gives other rows.
SIM_VERSION = "2.3"

#: Seed of the bundled dataset in ``data/``.
DEFAULT_SEED = 2023

#: Subset kinds, in file order.
KINDS: tuple[str, ...] = ("normal", "attack1", "attack2")

#: Rows per subset: the sizes of the paper's subsets 1, 2 and 3.
DEFAULT_ROWS: dict[str, int] = {"normal": 45001, "attack1": 16119, "attack2": 27856}

#: File names. They must not match ``AVP-*Dataset*.csv``, which .gitignore
#: keeps out of the repository to protect the real (unlicensed) files.
FILE_NAMES: dict[str, str] = {
    "normal": "sim-normal.csv.gz",
    "attack1": "sim-attack-1.csv.gz",
    "attack2": "sim-attack-2.csv.gz",
}

#: Factor of the released files' yaw rate, ``YawRate = 602.41 diff(YawAngle)``
#: [1/s] (a fixed step of 1.66 ms, whatever the real step).
YAW_RATE_FACTOR = 602.41

#: Columns of a simulated frame, in file order: the real ones, then the extras.
COLUMNS: tuple[str, ...] = schema.CANONICAL + tuple(c.name for c in schema.SIM_COLUMNS)

_SCENARIOS = ("cruise", "obstacle", "follow", "parked")

#: Named scenario mixes of the normal subset, an assumption either way (the
#: real normal file is not on hand). ``paper``: the paper's list of normal
#: behaviour, "driving at different speeds, obstacle detection and braking,
#: obstacle following", in equal parts. ``with-parked``: the same plus a
#: parked, disarmed car (35 % of runs), so ``ArmDisarm`` 0 occurs in normal
#: data too; no evidence on hand says the real normal file has such runs.
NORMAL_MIXES: dict[str, tuple[tuple[str, float], ...]] = {
    "paper": (("cruise", 1.0), ("obstacle", 1.0), ("follow", 1.0)),
    "with-parked": (
        ("cruise", 0.65 / 3),
        ("obstacle", 0.65 / 3),
        ("follow", 0.65 / 3),
        ("parked", 0.35),
    ),
}


def _pair(value: tuple[float, float], name: str, lo: float = 0.0) -> None:
    if len(value) != 2 or not (lo <= value[0] <= value[1]) or not all(map(math.isfinite, value)):
        raise AVPDataError(
            f"SimConfig.{name} must be a range (low, high) with {lo} <= low <= high, got {value!r}"
        )


@dataclass(frozen=True)
class LaserConfig:
    """Laser-blinding attack on the depth camera of a driving car.

    From ``onset`` seconds into an attacked run on, the beam alternates
    between blinded stretches (every frame reads 0, or empty with probability
    ``empty_share``) and clear ones (a frame reads short with probability
    ``spurious_share``, uniformly between the camera's minimum range and the
    true depth, else true); both durations are log-normal. A blinded stretch
    is either a short flicker of a few frames or, with a chance that grows
    with the attack's strength, a dark spell of about a second. Calibrated to
    the real moving-attack file (*measured*: 80 0/empty stretches in 16k
    rows, median 40 ms, 2-3 frames the commonest, 9 % of one frame, 30 % over
    8 frames and up to 3.8 s; valid ones median 20 ms, 74 % of one or two
    frames; one run of five without attack).

    Parameters
    ----------
    onset : (float, float)
        Range of the onset after a run starts [s].
    clean_runs : float
        Share of runs with no attack [-] (*measured*: one real run of five,
        the shortest, 5 % of the rows; 0.1 of the runs keeps the unattacked
        share of rows near that).
    blinded_median, clear_median : float
        Median durations of a short blinded flicker and of a clear stretch
        [s] (*measured*: flicker of 2-4 frames, clear stretches of 1-2).
    blinded_sigma, clear_sigma : float
        Their log-normal spreads [-] (a narrow flicker law: one-frame
        dropouts are rare on the real log).
    spell_share, spell_median, spell_sigma : float
        Chance at mean strength that a blinded stretch is a dark spell [-]
        (in (0, 1)), its median duration [s] and log-normal spread [-]
        (*measured*: 16 of the 80 real 0/empty stretches last 0.3-3.8 s and
        hold 87 % of the 0/empty time; the car stands still in them; their
        90th and 95th percentiles are 0.72 and 1.79 s, so the tail is short:
        2.2's 1.5 s and 1.0 made stills of 4-6 s, which the real car never
        has, and too many speed and throttle rows repeating at rest).
    spell_swing : float
        Log-odds of a dark spell per unit of the attack's log strength [-]:
        spells cluster in strong phases and flicker in weak ones, as on the
        real log (long runs of 20 ms / 20 ms flicker while the car creeps at
        0.3 m/s, dark spells of seconds around them).
    empty_share : float
        Share of blinded frames logged empty (NaN) rather than 0 [-].
    spurious_share : float
        Share of clear frames under attack that read short [-]. A clear
        frame whose true depth is outside the window reads short always:
        otherwise the frames that read true would drop out one at a time,
        a one-frame flicker the real log does not have.
    swing, swing_time : float
        How much the attack's strength wanders (log factor on the clear
        stretches and the dark spells; a flicker keeps its length) [-] and
        its time scale [s].
    slip : float
        Rate per m/s of speed at which the beam slips off the lens of a
        moving car, ending the blinded stretch [1/m]. Off by default since
        2.2: a dark spell that begins at speed stops the car within 0.2 s
        anyway, and the slip cut flickers down to one frame (2.1 had 2.0).
    rest_hold : float
        Chance that a clear stretch that begins while the car is at rest is
        skipped, the aim holding on a still car [-] (*measured*: 1 % of the
        real rows at rest read a valid distance, 41 % of the moving ones).
    start_blinded : float
        Chance that the attack starts with a blinded stretch [-] (*measured*:
        1 of the 4 attacked real runs starts reading 0; the others start on a
        valid reading).
    """

    onset: tuple[float, float] = (0.1, 0.6)
    clean_runs: float = 0.1
    blinded_median: float = 0.03
    blinded_sigma: float = 0.5
    clear_median: float = 0.012
    clear_sigma: float = 1.4
    empty_share: float = 0.0005
    spurious_share: float = 0.7
    swing: float = 0.8
    swing_time: float = 2.0
    slip: float = 0.0
    rest_hold: float = 0.6
    start_blinded: float = 0.2
    spell_share: float = 0.2
    spell_median: float = 0.9
    spell_sigma: float = 0.7
    spell_swing: float = 4.0

    def __post_init__(self) -> None:
        _pair(self.onset, "laser.onset")
        for name in ("blinded_median", "clear_median", "swing_time", "spell_median"):
            if not getattr(self, name) > 0:
                raise AVPDataError(
                    f"laser {name} must be positive [s], got {getattr(self, name)!r}"
                )
        for name in ("blinded_sigma", "clear_sigma", "swing", "slip", "spell_sigma"):
            if not getattr(self, name) >= 0:
                raise AVPDataError(f"laser {name} must be >= 0, got {getattr(self, name)!r}")
        for name in ("empty_share", "spurious_share", "clean_runs", "rest_hold", "start_blinded"):
            if not 0 <= getattr(self, name) <= 1:
                raise AVPDataError(f"laser {name} must lie in [0, 1], got {getattr(self, name)!r}")
        if not 0 < self.spell_share < 1:
            raise AVPDataError(f"laser spell_share must lie in (0, 1), got {self.spell_share!r}")


def _alternating(
    rng: np.random.Generator,
    duration: float,
    medians: tuple[float, float],
    sigmas: tuple[float, float],
    floor: float,
    start_on: bool,
    swing: float = 0.0,
    swing_time: float = 1.0,
    spell: tuple[float, float, float, float] | None = None,
) -> list[tuple[float, float]]:
    """(start, end) of the "on" stretches of a log-normal on/off process over ``duration``.

    The attack's strength wanders (an AR(1) of time scale ``swing_time``
    [s], about a fixed mean over the log): it multiplies the "on" medians by
    ``exp(swing z)`` and divides the "off" medians by it. With ``spell``
    (share, median [s], sigma), an "on" stretch is, with that share, a long
    dark spell of its own log-normal law instead of a short one (no draw
    without it, so the parked log keeps its rows).
    """
    step = 0.5  # the strength process on a 0.5 s grid [s]
    n_sw = int(duration / step) + 2
    strength = _ar1(rng, n_sw, 1.0, math.exp(-step / swing_time))
    strength -= strength.mean()
    s, on, out = 0.0, start_on, []
    while s < duration:
        i = 0 if on else 1
        z = swing * strength[min(int(s / step), n_sw - 1)]
        median, sigma = medians[i], sigmas[i]
        if not on:
            median *= math.exp(-z)
        elif spell is None:
            median *= math.exp(z)
        elif rng.random() < 1.0 / (1.0 + math.exp(-spell[0] - spell[3] * z)):
            # a dark spell, likelier and longer while the attack is strong; the
            # strength does not change the length of a short flicker
            median, sigma = spell[1] * math.exp(z), spell[2]
        length = max(floor, median * math.exp(sigma * rng.standard_normal()))
        if on:
            out.append((s, s + length))
        s += length
        on = not on
    return out


@dataclass(frozen=True)
class ParkedConfig:
    """A parked, disarmed car whose depth camera is watched (and attacked).

    Calibrated to the real stationary-attack file (``AVP-Abnormal-Dataset-2``,
    one continuous 46.4 s log; marked *measured*). The car does not move, so
    no closed loop runs: speeds, throttle, yaw and commands are exactly 0 as
    in the real file, and the rows are generated vectorised.

    Parameters
    ----------
    dt_choices, dt_weights : tuple of float
        Log steps [s] and their frequencies [-] (*measured*: 1.6 and 1.7 ms,
        26 % and 74 %).
    steer_level, steer_sd : float
        The idle servo's reading: jitter around ``steer_level`` [rad] with
        standard deviation ``steer_sd`` [rad] (*measured*: median 1.9 mrad,
        5th-95th percentile -1.8 to 5.1 mrad).
    steer_memory, steer_slow : float
        The jitter is white noise plus a slow AR(1) part with coefficient
        ``steer_memory`` per update [-] and share ``steer_slow`` of the
        variance [-] (*measured*: autocorrelation 0.43 at one update, 0.18
        at five, 0.04 at twenty).
    steer_period : float
        Steering update period [s] (*measured*: 8.4 ms).
    steer_skip : float
        Share of updates that repeat the last value [-] (*measured*: about a
        quarter of the update intervals are 16.7 ms).
    steer_spike_prob, steer_spike : float
        Probability [-] and size [rad] of a single-update spike (*measured*: 4
        of 3,770 updates near +/-0.09 rad).
    startup : (float, float)
        Window after the log starts in which the servo reads -0.5 rad [s]
        (*measured*: 40 rows between 0.025 and 0.107 s).
    background, background_sd : float
        Depth of the scene in front of the car [m] and the slow wander of that
        depth [m] (*measured*: valid readings' median 2.09 m, 2-s medians
        1.93-2.18 m).
    depth_sd : float
        Frame-to-frame depth noise [m].
    camera_period, camera_hold : float
        Frame period [s] (*measured*: 10 ms) and share of frames that repeat
        the last value [-].
    spurious_share : float
        Share of unblinded frames that read short under attack, uniformly
        between the camera's minimum range and the background [-]
        (*measured*: 5th percentile of valid readings 1.28 m).
    blinded_median, clear_median : float
        Median durations of blinded (0/empty) and clear stretches [s]
        (*measured*: 0.11 and 0.12 s; the blinded median is set to 0.12 s
        so that the 0 share comes out at the real 37 % on average over
        seeds, since the 0/empty flicker inside a stretch shortens it).
    stretch_sigma : float
        Log-normal spread of those durations [-] (*measured*: 10th-90th
        percentile 0.03-0.57 s).
    swing, swing_time : float
        How much the attack's strength wanders (log factor on the durations)
        [-] and its time scale [s] (*measured*: 0/empty share per 2 s window
        from 0.06 to 0.88).
    zero_run, empty_run : float
        Mean lengths, in frames, of the 0 and empty runs that alternate inside
        a blinded stretch [-] (*measured*: 37 % of rows 0, 11 % empty; 0 and
        empty frames alternate).
    depth_empty : float
        Probability of an empty frame without attack [-] (assumed).
    """

    dt_choices: tuple[float, ...] = (0.0016, 0.0017)
    dt_weights: tuple[float, ...] = (0.26, 0.74)
    steer_level: float = 0.0017
    steer_sd: float = 0.0021
    steer_memory: float = 0.94
    steer_slow: float = 0.45
    steer_period: float = 0.00835
    steer_skip: float = 0.2
    steer_spike_prob: float = 0.001
    steer_spike: float = 0.09
    startup: tuple[float, float] = (0.025, 0.107)
    background: float = 2.09
    background_sd: float = 0.05
    depth_sd: float = 0.06
    camera_period: float = 0.010
    camera_hold: float = 0.05
    spurious_share: float = 0.15
    blinded_median: float = 0.12
    clear_median: float = 0.12
    stretch_sigma: float = 1.3
    swing: float = 0.15
    swing_time: float = 8.0
    zero_run: float = 3.5
    empty_run: float = 1.2
    depth_empty: float = 0.0005

    def __post_init__(self) -> None:
        if len(self.dt_choices) != len(self.dt_weights) or not self.dt_choices:
            raise AVPDataError("ParkedConfig.dt_choices and dt_weights must have the same length")
        if min(self.dt_choices) <= 0 or min(self.dt_weights) < 0 or sum(self.dt_weights) <= 0:
            raise AVPDataError("ParkedConfig.dt_choices must be positive [s], dt_weights >= 0")
        _pair(self.startup, "parked.startup")
        positive = (
            "steer_period", "camera_period", "background", "blinded_median", "clear_median",
            "swing_time", "zero_run", "empty_run",
        )  # fmt: skip
        for name in positive:
            if not getattr(self, name) > 0:
                raise AVPDataError(
                    f"ParkedConfig.{name} must be positive, got {getattr(self, name)!r}"
                )
        for name in ("steer_memory", "steer_slow", "steer_skip", "steer_spike_prob", "camera_hold",
                     "spurious_share", "depth_empty"):  # fmt: skip
            if not 0 <= getattr(self, name) < 1:
                raise AVPDataError(
                    f"ParkedConfig.{name} must lie in [0, 1), got {getattr(self, name)!r}"
                )


def _positive(obj, names: tuple[str, ...]) -> None:
    for name in names:
        if not getattr(obj, name) > 0:
            raise AVPDataError(f"SimConfig.{name} must be positive, got {getattr(obj, name)!r}")


def _unit(obj, names: tuple[str, ...], closed: bool = False) -> None:
    for name in names:
        value = getattr(obj, name)
        if not (0 <= value <= 1 if closed else 0 <= value < 1):
            raise AVPDataError(
                f"SimConfig.{name} must lie in [0, 1{']' if closed else ')'}, got {value!r}"
            )


@dataclass(frozen=True)
class ClockConfig:
    """The log clock and the runs of a file.

    Parameters
    ----------
    dt_choices : tuple of float
        Log time steps [s] (*measured*: 1.0, 1.6, 1.7, 2.0 ms).
    dt_weights : tuple of float
        Their frequencies [-] (*measured*).
    run_seconds : (float, float)
        Range of run durations [s] (real runs: 1.3-12 s).
    gap : (float, float)
        Range of the pauses between runs [s] (*measured*: 9-21 s).
    start_time : (float, float)
        Range of the first timestamp of a file [s].
    """

    dt_choices: tuple[float, ...] = (0.0010, 0.0016, 0.0017, 0.0020)
    dt_weights: tuple[float, ...] = (0.107, 0.226, 0.453, 0.214)
    run_seconds: tuple[float, float] = (1.5, 7.0)
    gap: tuple[float, float] = (9.0, 21.0)
    start_time: tuple[float, float] = (5.0, 40.0)

    def __post_init__(self) -> None:
        if len(self.dt_choices) != len(self.dt_weights) or not self.dt_choices:
            raise AVPDataError(
                "SimConfig.dt_choices and dt_weights must have the same, non-zero length"
            )
        if min(self.dt_choices) <= 0 or min(self.dt_weights) < 0 or sum(self.dt_weights) <= 0:
            raise AVPDataError(
                "SimConfig.dt_choices must be positive [s] and dt_weights non-negative"
            )
        for name in ("run_seconds", "gap", "start_time"):
            _pair(getattr(self, name), name)
        if self.run_seconds[0] <= 0:
            raise AVPDataError("SimConfig.run_seconds must be positive [s]")


@dataclass(frozen=True)
class DriveConfig:
    """Longitudinal control, motor and speed sensor of a driving car.

    Parameters
    ----------
    kinematic_below : float
        Speed below which the kinematic model replaces the dynamic one [m/s].
    motor_gain : float
        Acceleration per unit throttle ``K`` [m/s^2] (*measured*: 7.5-9.3).
    brake_gain : float
        The same when the throttle opposes the motion [m/s^2] (*measured*:
        a blinded real car at 0.6-1.5 m/s, throttle about -0.3 v, slows at
        about 13 m/s^2).
    brake_deadband : float
        Dead band of the controller's reverse (braking) output [-]: a
        throttle of ``-u`` brakes with ``brake_gain (u - brake_deadband)``
        (*measured*: a blinded real car rolling at 0.4 m/s, throttle about
        -0.1, slows at only 1-3 m/s^2, one at 1.4 m/s with -0.35 at 10-15).
    reset_speed : float
        The integrator resets when the speed command drops only while the
        logged speed exceeds this [m/s] (*measured*: a stopped real car holds
        a small negative throttle, below -0.001 on 96 % of its rows at
        rest; a blink of the camera at rest does not zero it).
    motor_lag : float
        Motor time constant ``tau`` [s].
    drag : float
        Linear drag ``c`` [1/s].
    rolling : float
        Rolling resistance ``a_roll`` [m/s^2] (*measured*: with ``drag`` 0.6,
        cruising at 1.75 m/s takes throttle 0.2, as on the real log).
    breakaway : float
        Motor acceleration needed to move a car at rest [m/s^2] (dead band).
    kp, ki : float
        PI gains of the throttle, [1/(m/s)] and [1/m] (*measured*: a fit
        ``throttle = 0.27 (v_des - v) + 0.17 v_des - 0.017`` holds on the real
        log with an error of 0.027; ``ki`` 0.15 puts the throttle a stopped
        car holds at -0.03 to -0.005, as on the real log).
    feedforward : float
        Throttle per unit desired speed [1/(m/s)] (*measured*: 0.17). The
        integrator resets when the speed command drops to 0 on a moving car
        and then integrates the braking, so a stopped car holds a small
        negative throttle, different at each stop, as in the real log.
    throttle_range : (float, float)
        Throttle clip [-] (*measured*: -0.54 to 0.77).
    integral_limit : float
        Largest throttle share of the integral term [-] (anti-windup).
    ramp_start, ramp_rate : float
        Speed ramp start [m/s] and rate [m/s^2] (*measured*: 0.42, 1.0).
    ramp_share : float
        Share of runs that start with the ramp; the others are cut from a
        drive already at its set speed [-] (*measured*: 1 of 5 real runs).
    corner_gain, corner_power : float
        Slow-down in curves, ``v_des = v_cmd (1 - g |delta_cmd|^p)`` [-]
        (*measured* fit: g = 1.414, p = 1.5; 0.5 at the 0.5 rad clip).
    cruise_speeds : tuple of float
        Set speeds a normal run picks from, equally likely [m/s] (the
        normal runs drive 'at different velocities': an assumption).
    attack_speeds : tuple of float
        The same for moving-attack runs [m/s] (*measured*: the command
        reaches 1.74-1.75 m/s in every real attack run).
    start_moving : float
        Share of the runs cut from a drive that start rolling, at 20-60 % of
        the set speed [-] (*measured*: 2 of 5 real runs start at 0.34 and
        0.76 m/s).
    twitch_rate : float
        Rate of stiction twitches of a car at rest and armed [1/s].
    twitch_speed : (float, float)
        Range of a twitch's speed kick [m/s] (real: spikes to 0.3 m/s).
    encoder_noise, encoder_noise_rel : float
        Encoder speed noise, ``sigma = a + b |v|`` [m/s], [-].
    encoder_tau, encoder_floor : float
        The logged speed is the encoder's through a first-order filter of
        time constant ``encoder_tau`` [s]; at rest it decays to a floor of
        ``+/-encoder_floor`` [m/s] (*measured*: 3 % per 1.7 ms step at rest,
        floor 1.86e-13 m/s; the real moving file has no exact 0).
    stop_rebound : (float, float)
        Range of the logged speed's rebound below 0 when the car stops [m/s]
        (*measured*: 1st percentile -0.03 m/s).
    rebound_share : float
        Share of stops with that rebound; after the others the logged speed
        decays to the floor from above [-] (*measured*: 10 % of the real rows
        at rest read below -1.5e-4 m/s, the median is the +1.86e-13 floor).
    """

    kinematic_below: float = 0.3
    motor_gain: float = 8.5
    brake_gain: float = 40.0
    brake_deadband: float = 0.08
    reset_speed: float = 0.05
    motor_lag: float = 0.03
    drag: float = 0.6
    rolling: float = 0.64
    breakaway: float = 0.9
    kp: float = 0.28
    ki: float = 0.15
    feedforward: float = 0.114
    throttle_range: tuple[float, float] = (-0.55, 0.8)
    integral_limit: float = 0.2
    ramp_start: float = 0.42
    ramp_rate: float = 1.0
    ramp_share: float = 0.2
    corner_gain: float = 1.414
    corner_power: float = 1.5
    cruise_speeds: tuple[float, ...] = (1.0, 1.25, 1.5, 1.75, 1.75, 1.75, 1.75, 1.75)
    attack_speeds: tuple[float, ...] = (1.75,)
    start_moving: float = 0.5
    twitch_rate: float = 0.05
    twitch_speed: tuple[float, float] = (0.03, 0.3)
    encoder_noise: float = 0.003
    encoder_noise_rel: float = 0.01
    encoder_tau: float = 0.056
    encoder_floor: float = 1.86e-13
    stop_rebound: tuple[float, float] = (0.0, 0.06)
    rebound_share: float = 0.5

    def __post_init__(self) -> None:
        for name in ("twitch_speed", "stop_rebound"):
            _pair(getattr(self, name), name)
        _positive(self, ("kinematic_below", "motor_gain", "motor_lag", "breakaway",
                         "integral_limit", "ramp_rate", "encoder_tau"))  # fmt: skip
        _unit(self, ("ramp_share", "start_moving", "rebound_share"), closed=True)
        if not 0 <= self.brake_deadband < self.throttle_range[1]:
            raise AVPDataError(
                f"SimConfig.brake_deadband must lie in [0, max throttle), got {self.brake_deadband!r}"
            )
        if not self.attack_speeds or min(self.attack_speeds) <= 0:
            raise AVPDataError("SimConfig.attack_speeds must be positive [m/s]")
        if not self.throttle_range[0] < 0 < self.throttle_range[1]:
            raise AVPDataError(
                f"SimConfig.throttle_range must be (negative, positive), got {self.throttle_range!r}"
            )
        if not self.cruise_speeds or min(self.cruise_speeds) <= 0:
            raise AVPDataError("SimConfig.cruise_speeds must be positive [m/s]")


@dataclass(frozen=True)
class SteeringConfig:
    """The line follower and the steering servo.

    Parameters
    ----------
    steer_period : float
        Steering command update period [s] (*measured*: 8.4 ms).
    track : tuple of (float, float)
        The testbed's closed track as segments (length [m], steering that
        follows it [rad]); runs start at stratified places on it (each block
        of six runs one in each sixth of the loop; an assumption: where the
        real runs started is not known). The default's steering
        distribution matches the real log's (median 0.17 rad, 5th-95th
        percentile -0.13 to 0.26 rad, 1st -0.23 rad: two left-hand stretches
        hold 14 % of the loop): a blinded real car travels 0.1-2 m in a run,
        so each run sits on one or two segments.
    steer_tau : float
        Time constant of the steering's approach to the curvature [s].
    steer_noise, steer_memory : float
        Slow wander of the line follower, an AR(1) process ``a[j] = phi
        a[j-1] + e[j]``: innovation standard deviation [rad] and ``phi`` [-]
        (the level wanders by a few 0.01 rad over seconds: the real
        steering's rank autocorrelation at 1 s is 0.63).
    steer_white : float
        Update-to-update jitter on top, white [rad] (*measured*: real steps
        median 0.007 rad; 2.1 made them with a fast AR(1), which lost the
        level within a second).
    steer_jump_prob, steer_jump : float
        Probability [-] and size (standard deviation) [rad] of single-update
        corrections (real steps: 99th percentile 0.12 rad; 0.2 rad lets a few
        reach the 0.5 rad clip, as on both real files).
    steer_limit : float
        Steering clip [rad] (*measured*: 0.5).
    servo_rate, servo_lag : float
        Servo rate limit [rad/s] and time constant [s].
    """

    steer_period: float = 0.0084
    track: tuple[tuple[float, float], ...] = (
        (1.5, 0.19), (1.0, 0.0), (1.5, 0.2), (0.9, -0.18), (1.5, 0.17), (0.6, -0.10), (1.0, 0.10),
        (1.5, 0.24), (1.0, 0.21),
    )  # fmt: skip
    steer_tau: float = 0.25
    steer_noise: float = 0.003
    steer_memory: float = 0.995
    steer_jump_prob: float = 0.03
    steer_jump: float = 0.2
    steer_white: float = 0.006
    steer_limit: float = 0.5
    servo_rate: float = 6.0
    servo_lag: float = 0.02

    def __post_init__(self) -> None:
        if not self.track or any(len(s) != 2 or not s[0] > 0 for s in self.track):
            raise AVPDataError(
                f"SimConfig.track must be (length [m] > 0, steering [rad]) segments, got {self.track!r}"
            )
        _positive(self, ("steer_period", "steer_tau", "steer_limit", "servo_rate", "servo_lag"))
        _unit(self, ("steer_jump_prob", "steer_memory"))


@dataclass(frozen=True)
class CameraConfig:
    """The depth camera.

    Parameters
    ----------
    camera_period : float
        Depth camera frame period [s] (*measured*: 10 ms).
    camera_drop : float
        Probability that a frame is skipped and the last value held [-].
    depth_min, depth_max : float
        Valid depth window [m] (*measured*: 0.96-2.44 m); outside, 0.
    depth_noise : float
        Depth noise, ``sigma = k d^2`` [1/m].
    depth_empty : float
        Probability of an empty (NaN) frame without attack [-].
    """

    camera_period: float = 0.010
    camera_drop: float = 0.05
    depth_min: float = 0.95
    depth_max: float = 2.45
    depth_noise: float = 0.005
    depth_empty: float = 0.0005

    def __post_init__(self) -> None:
        _positive(self, ("camera_period", "depth_min"))
        if not self.depth_min < self.depth_max:
            raise AVPDataError("SimConfig.depth_min must be below depth_max [m]")
        _unit(self, ("camera_drop", "depth_empty"))


@dataclass(frozen=True)
class SceneConfig:
    """What the depth camera of a driving car sees.

    Parameters
    ----------
    view : (float, float)
        Range of the depth of a newly seen object [m] (*measured*: 95 % of
        the real valid readings lie below 1.92 m).
    view_empty : float
        Probability that a new view has nothing in range [-].
    view_rate_cruise, view_rate_obstacle : float
        Rate at which the view changes with travel [1/m] when cruising (the
        track turns, the car rarely gets near anything) and in obstacle runs
        (an obstacle stays in view until the car stops before it).
    dwell : (float, float)
        Range of the wait before a blocked or empty view changes (obstacle
        removed, someone walks by) [s].
    lead_speed : (float, float)
        Range of the lead object's speed in following runs [m/s].
    """

    view: tuple[float, float] = (1.0, 2.0)
    view_empty: float = 0.15
    view_rate_cruise: float = 3.0
    view_rate_obstacle: float = 0.15
    dwell: tuple[float, float] = (0.5, 4.0)
    lead_speed: tuple[float, float] = (0.0, 1.2)

    def __post_init__(self) -> None:
        for name in ("view", "dwell", "lead_speed"):
            _pair(getattr(self, name), name)
        _unit(self, ("view_empty",))


@dataclass(frozen=True)
class SimConfig:
    """Every parameter of the simulator, in SI units, in small typed parts.

    Defaults are calibrated to the real moving-attack file (subset 2) where it
    shows the quantity (marked *measured*) and are assumptions otherwise; the
    parked car (subset 3) is :class:`ParkedConfig`. Replace a part to change
    it, e.g. ``SimConfig(clock=ClockConfig(gap=(5.0, 10.0)))``.

    Parameters
    ----------
    clock : ClockConfig
    drive : DriveConfig
    steering : SteeringConfig
    camera : CameraConfig
    scene : SceneConfig
    laser : LaserConfig
        Attack on a driving car (``attack1``).
    parked : ParkedConfig
        The parked, disarmed car: ``attack2`` (attacked) and the normal mix's
        ``parked`` runs (not attacked).
    params : VehicleParams
        Vehicle (default :data:`avpviz.vehicle.QCAR_PHYSICAL`, 65 N/rad axle
        cornering stiffness).
    normal_mix : tuple of (str, float)
        Scenario weights of the normal runs: an **assumption** (the real
        normal file cannot be had offline); see :data:`NORMAL_MIXES`. The
        default is the paper's own list of normal scenarios.
    attack1_mix : tuple of (str, float)
        Scenario weights of the moving-attack runs (``attack2`` is one
        parked log).
    """

    clock: ClockConfig = field(default_factory=ClockConfig)
    drive: DriveConfig = field(default_factory=DriveConfig)
    steering: SteeringConfig = field(default_factory=SteeringConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    scene: SceneConfig = field(default_factory=SceneConfig)
    laser: LaserConfig = field(default_factory=LaserConfig)
    parked: ParkedConfig = field(default_factory=ParkedConfig)
    params: vehicle.VehicleParams = vehicle.QCAR_PHYSICAL
    normal_mix: tuple[tuple[str, float], ...] = NORMAL_MIXES["paper"]
    attack1_mix: tuple[tuple[str, float], ...] = (
        ("cruise", 0.35),
        ("obstacle", 0.35),
        ("follow", 0.3),
    )

    def __post_init__(self) -> None:
        parts = (
            ("clock", ClockConfig), ("drive", DriveConfig), ("steering", SteeringConfig),
            ("camera", CameraConfig), ("scene", SceneConfig), ("laser", LaserConfig),
            ("parked", ParkedConfig),
        )  # fmt: skip
        for name, cls in parts:
            if not isinstance(getattr(self, name), cls):
                raise AVPDataError(
                    f"SimConfig.{name} must be a {cls.__name__}, got {type(getattr(self, name)).__name__}"
                )
        for name in ("normal_mix", "attack1_mix"):
            mix = getattr(self, name)
            if (
                not mix
                or any(s not in _SCENARIOS or w < 0 for s, w in mix)
                or sum(w for _, w in mix) <= 0
            ):
                raise AVPDataError(
                    f"SimConfig.{name} must pair scenarios from {_SCENARIOS} with weights >= 0, got {mix!r}"
                )


# --------------------------------------------------------------------------- lateral model


@lru_cache(maxsize=8)
def _lateral_table(
    params: vehicle.VehicleParams, dts: tuple[float, ...], v_lo: float, v_hi: float, step: float
) -> tuple[np.ndarray, np.ndarray, float, float]:
    """Exact ZOH matrices of the textbook model on a speed grid, per log step.

    Returns ``Ad[j, i]``, ``Bd[j, i]`` for step ``dts[j]`` and speed
    ``v_lo + i step``; the simulator uses the nearest grid speed (the matrices
    change by under 1 % per 0.01 m/s above ``v_lo``).
    """
    grid = np.arange(v_lo, v_hi + step / 2, step)
    A, B = vehicle.state_space(params, grid, convention="textbook")
    Ad = np.empty((len(dts), grid.size, 2, 2))
    Bd = np.empty((len(dts), grid.size, 2))
    for j, dt in enumerate(dts):
        Ad[j], Bd[j] = vehicle.discretize(A, B, dt)
    return Ad, Bd, v_lo, step


@lru_cache(maxsize=8)
def _lateral_lists(
    params: vehicle.VehicleParams, dts: tuple[float, ...], v_lo: float
) -> tuple[list[list[tuple[float, ...]]], float, float]:
    """:func:`_lateral_table` as nested lists of (a00, a01, a10, a11, b0, b1), for the loop."""
    step = 0.01
    Ad, Bd, v_lo, step = _lateral_table(params, dts, v_lo, 2.5, step)
    flat = np.concatenate([Ad.reshape(*Ad.shape[:2], 4), Bd], axis=-1)
    return [[tuple(row) for row in per_dt.tolist()] for per_dt in flat], v_lo, step


# --------------------------------------------------------------------------- one run


#: Runs per block of stratified track positions: about the runs of one attack file (5 real).
_STRATA = 6


def _stratified(rng: np.random.Generator, m: int = _STRATA) -> Iterator[float]:
    """Endless start positions of successive runs on the track, as shares of the loop.

    Each block of ``m`` runs takes one position from each ``m``-th of the
    loop, in random order: a file of a few runs then samples the whole track
    rather than hinging on a few independent draws (a blinded car travels
    0.1-2 m in a run, so each run's steering is that of one or two segments,
    and the realism suite compares the quantiles of one whole file).
    """
    while True:
        yield from ((rng.permutation(m) + rng.random(m)) / m).tolist()


def _scenario_draw(rng: np.random.Generator, mix: tuple[tuple[str, float], ...]) -> str:
    names = [s for s, _ in mix]
    w = np.array([w for _, w in mix], dtype=float)
    return names[int(rng.choice(len(names), p=w / w.sum()))]


def _blinded_frames(
    rng: np.random.Generator, n_cam: int, period: float, laser: LaserConfig
) -> tuple[float, list[bool]]:
    """Attack onset [s] (inf: a clean run) and, per camera frame, whether it is blinded."""
    if rng.random() < laser.clean_runs:
        return math.inf, [False] * n_cam
    onset = rng.uniform(*laser.onset)
    frame_t = onset + np.arange(n_cam) * period
    blind = np.zeros(n_cam, dtype=bool)
    stretches = _alternating(
        rng, n_cam * period, (laser.blinded_median, laser.clear_median),
        (laser.blinded_sigma, laser.clear_sigma), period, bool(rng.random() < laser.start_blinded),
        laser.swing, laser.swing_time,
        (math.log(laser.spell_share / (1.0 - laser.spell_share)), laser.spell_median,
         laser.spell_sigma, laser.spell_swing),
    )  # fmt: skip
    for a, b in stretches:
        blind[(frame_t - onset >= a) & (frame_t - onset < b)] = True
    return onset, blind.tolist()


@dataclass(frozen=True)
class _Streams:
    """Randomness of one driving run, drawn before the loop (one block per stream)."""

    u: list  # per row: scene, twitch, twitch size / rebound, view change [-]
    enc: list  # per row: encoder noise [-]
    steer_add: list  # per steering update: line-follower jitter [rad]
    cam_u: list  # per camera frame: drop, empty, spurious, short reading [-]
    cam_noise: list  # per camera frame: depth noise [-]
    onset: float  # attack onset [s] (inf: no attack)
    blind: list  # per camera frame: blinded [bool]
    slip: float  # chance per frame and m/s that the beam slips off the lens [s/m]


def _steer_jitter(rng: np.random.Generator, n: int, st: SteeringConfig) -> list:
    """Line-follower jitter per update: AR(1) wander plus rare single-update corrections [rad]."""
    eps = rng.standard_normal(n) * st.steer_noise
    wander = np.empty(n)
    level = rng.standard_normal() * st.steer_noise / math.sqrt(1.0 - st.steer_memory**2)
    for j, e in enumerate(eps.tolist()):
        level = st.steer_memory * level + e
        wander[j] = level
    spikes = np.where(
        rng.random(n) < st.steer_jump_prob, rng.standard_normal(n) * st.steer_jump, 0.0
    )
    white = rng.standard_normal(n) * st.steer_white
    return (wander + spikes + white).tolist()


def _run_streams(
    rng: np.random.Generator,
    n: int,
    duration: float,
    laser: LaserConfig | None,
    cfg: SimConfig,
) -> _Streams:
    """Draw every per-row, per-update and per-frame random number of a run of ``duration`` [s]."""
    u = rng.random((n, 4)).tolist()
    enc = rng.standard_normal(n).tolist()
    steer_add = _steer_jitter(rng, int(duration / cfg.steering.steer_period) + 3, cfg.steering)
    n_cam = int(duration / cfg.camera.camera_period) + 3
    cam_u = rng.random((n_cam, 4)).tolist()
    cam_noise = rng.standard_normal(n_cam).tolist()
    if laser is not None:
        onset, blind = _blinded_frames(rng, n_cam, cfg.camera.camera_period, laser)
        slip = laser.slip * cfg.camera.camera_period
    else:
        onset, blind, slip = math.inf, [False] * n_cam, 0.0
    return _Streams(u, enc, steer_add, cam_u, cam_noise, onset, blind, slip)


def _simulate_run(  # noqa: C901, PLR0915  one run drawn from one rng in a fixed order: a split must keep every draw in place (the byte-for-byte data test guards it)
    rng: np.random.Generator,
    dt: np.ndarray,
    dt_index: np.ndarray,
    scenario: str,
    laser: LaserConfig | None,
    cfg: SimConfig,
    place: float | None = None,
) -> dict[str, np.ndarray]:
    """Simulate one contiguous run; ``dt[k]`` is the step into row ``k`` (dt[0] unused).

    ``place`` is where on the track the run starts, as a share of the loop
    (None: drawn uniformly from ``rng``).

    A plain Python loop over rows with local floats: the closed loop (camera
    gate -> speed command -> throttle -> speed -> distance) cannot be
    vectorised, and scalar numpy operations would be ten times slower.
    """
    n = dt.size
    tau = np.concatenate([[0.0], np.cumsum(dt[1:])])  # time since run start [s]
    params = cfg.params
    wheelbase, lr = params.wheelbase, params.lr
    table, v_lo, v_step = _lateral_lists(
        params, tuple(cfg.clock.dt_choices), cfg.drive.kinematic_below
    )
    n_grid = len(table[0])

    v_set = float(rng.choice(cfg.drive.cruise_speeds if laser is None else cfg.drive.attack_speeds))
    # How often the view changes with travel [1/m]: the track turns, or not.
    view_per_m = {
        "cruise": cfg.scene.view_rate_cruise,
        "obstacle": cfg.scene.view_rate_obstacle,
    }.get(scenario, 0.0)
    lead = scenario == "follow"

    streams = _run_streams(rng, n, float(tau[-1]), laser, cfg)
    u, enc, steer_add = streams.u, streams.enc, streams.steer_add
    cam_u, cam_noise, onset, blind, slip = (
        streams.cam_u, streams.cam_noise, streams.onset, streams.blind, streams.slip,
    )  # fmt: skip
    empty_share = laser.empty_share if laser is not None else 0.0
    spurious_share = laser.spurious_share if laser is not None else 0.0
    rest_hold = laser.rest_hold if laser is not None else 0.0

    view_lo, view_hi = cfg.scene.view
    view_empty = cfg.scene.view_empty

    def new_view() -> float:
        # Depth of the next thing in view [m]; inf when nothing is in range.
        if rng.random() < view_empty:
            return math.inf
        return rng.uniform(view_lo, view_hi)

    # Parameters as locals (attribute look-ups dominate a Python loop).
    lo, hi = cfg.camera.depth_min, cfg.camera.depth_max
    depth_noise, camera_drop, depth_empty, cam_period = (
        cfg.camera.depth_noise, cfg.camera.camera_drop, cfg.camera.depth_empty, cfg.camera.camera_period,
    )  # fmt: skip
    steer_period, steer_gain, steer_limit = (
        cfg.steering.steer_period,
        min(1.0, cfg.steering.steer_period / cfg.steering.steer_tau),
        cfg.steering.steer_limit,
    )
    seg_ends = np.cumsum([s[0] for s in cfg.steering.track]).tolist()
    seg_steer = [s[1] for s in cfg.steering.track]
    loop = seg_ends[-1]
    s0 = rng.uniform(0.0, loop)  # where on the track the run starts [m] ...
    if place is not None:
        s0 = place * loop  # ... unless given as a share of the loop (stratified)
    kp, ki, kff = cfg.drive.kp, cfg.drive.ki, cfg.drive.feedforward
    thr_lo, thr_hi = cfg.drive.throttle_range
    i_max = cfg.drive.integral_limit
    ramp_rate, gain, brake_gain, lag = (
        cfg.drive.ramp_rate,
        cfg.drive.motor_gain,
        cfg.drive.brake_gain,
        cfg.drive.motor_lag,
    )
    corner_gain, corner_power = cfg.drive.corner_gain, cfg.drive.corner_power
    drag, rolling, breakaway = cfg.drive.drag, cfg.drive.rolling, cfg.drive.breakaway
    brake_dead, reset_speed = cfg.drive.brake_deadband, cfg.drive.reset_speed
    twitch_rate, (tw_lo, tw_hi) = cfg.drive.twitch_rate, cfg.drive.twitch_speed
    enc_a, enc_b = cfg.drive.encoder_noise, cfg.drive.encoder_noise_rel
    enc_tau, enc_floor = cfg.drive.encoder_tau, cfg.drive.encoder_floor
    rb_lo, rb_hi = cfg.drive.stop_rebound
    rb_share = cfg.drive.rebound_share
    servo_rate, servo_lag = cfg.steering.servo_rate, cfg.steering.servo_lag
    lead_lo, lead_hi = cfg.scene.lead_speed
    dwell_lo, dwell_hi = cfg.scene.dwell
    dts = dt.tolist()
    taus = tau.tolist()
    idx = dt_index.tolist()

    # States.
    x = 0.0  # travelled distance [m]
    obj = rng.uniform(view_lo, view_hi) if lead else new_view()  # object position [m]
    lead_v = rng.uniform(lead_lo, lead_hi) if lead else 0.0
    blocked_since = -1.0  # time the view became blocked or empty [s]; -1: it is not
    dwell = rng.uniform(dwell_lo, dwell_hi)
    v = 0.0  # true speed [m/s]
    acc = 0.0  # motor acceleration [m/s^2]
    integ = 0.0  # PI integrator [m]
    v_meas = 0.0
    # Some runs start with the drive (ramp from its start), the others are
    # cut from a drive whose ramp already reached the set speed.
    ramp = cfg.drive.ramp_start if rng.random() < cfg.drive.ramp_share else v_set
    if ramp == v_set and rng.random() < cfg.drive.start_moving:
        # cut from a drive in motion: the car already rolls (true, logged and motor states agree)
        v = v_meas = v_set * rng.uniform(0.2, 0.6)
        acc = drag * v + rolling
    v_cmd = v_des = thr = 0.0
    base = seg_steer[bisect.bisect_right(seg_ends, s0) % len(seg_steer)]
    delta_cmd = min(steer_limit, max(-steer_limit, base))
    delta_w = delta_cmd  # road-wheel angle [rad]
    vy = r = 0.0
    d_held = 0.0
    gate = False
    next_cam = next_steer = 0.0
    i_cam = i_steer = 0
    slipped = held = False

    o_vdes, o_vx, o_d, o_delta, o_vcmd, o_thr, o_laser, o_vy, o_r = ([0.0] * n for _ in range(9))

    for k in range(n):
        h = dts[k] if k else 0.0
        t = taus[k]
        uk = u[k]
        # --- scene: the lead moves; the view changes with travel or after a dwell
        if lead:
            if uk[0] < 0.5 * h:  # the lead changes speed about every 2 s
                lead_v = rng.uniform(lead_lo, lead_hi)
            if obj - x > hi - 0.15:
                lead_v = 0.0  # the lead waits rather than leave the view
            obj += lead_v * h
        if view_per_m and uk[3] < view_per_m * (v if v > 0 else -v) * h:
            obj = x + new_view()  # the track turns: something else comes into view
        d_true = obj - x
        if lo <= d_true <= hi:
            blocked_since = -1.0
        elif blocked_since < 0:
            blocked_since = t
        elif t - blocked_since > dwell:  # obstacle removed, or something comes into view
            obj = x + (rng.uniform(view_lo, view_hi) if lead else new_view())
            blocked_since = -1.0
            dwell = rng.uniform(dwell_lo, dwell_hi)
        # --- laser state at this row
        on = t >= onset
        # --- depth camera frame (~100 Hz), held in the log between frames
        if t >= next_cam:
            cu = cam_u[i_cam]
            if cu[0] >= camera_drop:  # else the frame is skipped and the value held
                d_true = obj - x
                if d_true < 2.0 * hi:
                    reading = d_true + depth_noise * d_true * d_true * cam_noise[i_cam]
                else:
                    reading = 0.0
                valid = lo <= reading <= hi
                if not valid:
                    reading = 0.0  # out of the valid window: the camera reports 0
                if on:
                    # The beam slips off the lens of a moving car and stays off
                    # until the next blinded stretch begins.
                    b = blind[i_cam]
                    if b and not (i_cam and blind[i_cam - 1]):
                        slipped = False
                    if b:
                        held = False
                    elif i_cam and blind[i_cam - 1]:
                        # a clear stretch begins: on a car at rest the aim holds
                        held = v == 0.0 and cu[1] < rest_hold
                    b = b or held
                    if b and not slipped and cu[1] < slip * (v if v > 0 else -v):
                        slipped = True
                    if b and not slipped:
                        reading = math.nan if cu[2] < empty_share else 0.0
                    elif cu[2] < spurious_share or not valid:
                        reading = lo + ((reading if valid else hi) - lo) * cu[3] * cu[3]
                elif cu[1] < depth_empty:
                    reading = math.nan
                d_held = reading
                if reading == reading:  # an empty frame leaves the gate as it was
                    gate = reading > 0.0
            i_cam += 1
            next_cam += cam_period
        # --- steering command (line follower), ~8.4 ms
        if t >= next_steer:
            track = seg_steer[bisect.bisect_right(seg_ends, (s0 + x) % loop) % len(seg_steer)]
            base += (track - base) * steer_gain
            raw = base + steer_add[i_steer]
            delta_cmd = (
                steer_limit if raw > steer_limit else (-steer_limit if raw < -steer_limit else raw)
            )
            i_steer += 1
            next_steer += steer_period
        # --- speed command and PI throttle
        ramp += ramp_rate * h
        if ramp > v_set:
            ramp = v_set
        if gate:
            v_cmd = ramp
        else:
            if v_cmd > 0.0 and v_meas > reset_speed:
                integ = 0.0  # the controller resets when the command drops on a moving car ...
            v_cmd = 0.0  # ... then integrates the braking: a stop holds a small negative throttle
        v_des = v_cmd * (
            1.0 - corner_gain * (delta_cmd if delta_cmd > 0 else -delta_cmd) ** corner_power
        )
        e = v_des - v_meas
        thr = kp * e + kff * v_des + ki * (integ + e * h)
        if thr >= thr_hi:
            thr = thr_hi
        elif thr <= thr_lo:
            thr = thr_lo
        else:
            integ += e * h  # anti-windup: integrate only when not saturated
            if ki * integ > i_max:
                integ = i_max / ki
            elif ki * integ < -i_max:
                integ = -i_max / ki
        # --- motor, friction, stiction
        # The speed controller brakes harder than it drives (measured: ~15 vs ~8.5 m/s^2).
        if thr * v < 0.0:  # braking: the speed controller's reverse output has a dead band
            mag = (thr if thr > 0.0 else -thr) - brake_dead
            drive = brake_gain * (mag if thr > 0.0 else -mag) if mag > 0.0 else 0.0
        else:
            drive = gain * thr
        acc += (drive - acc) * (h / lag if h < lag else 1.0)
        if v == 0.0:
            if acc > breakaway or acc < -breakaway:
                v = (acc - math.copysign(rolling, acc)) * h
            elif uk[1] < twitch_rate * h:
                v = tw_lo + (tw_hi - tw_lo) * uk[2]
        else:
            v_new = v + (acc - drag * v - math.copysign(rolling, v)) * h
            if v_new * v <= 0.0:
                v_new = 0.0  # braked to a stop: the drive lets go, friction holds
                acc = 0.0
                if uk[1] < rb_share:
                    # the encoder's estimate rebounds past 0, then decays (real log)
                    v_meas = -(rb_lo + (rb_hi - rb_lo) * uk[2])
            v = v_new
        x += v * h
        # --- servo and lateral dynamics (true states)
        step = (delta_cmd - delta_w) * (h / servo_lag if h < servo_lag else 1.0)
        max_step = servo_rate * h
        delta_w += max_step if step > max_step else (-max_step if step < -max_step else step)
        if v >= v_lo:
            i = int((v - v_lo) / v_step + 0.5)
            a00, a01, a10, a11, b0, b1 = table[idx[k]][i if i < n_grid else n_grid - 1]
            vy, r = a00 * vy + a01 * r + b0 * delta_w, a10 * vy + a11 * r + b1 * delta_w
        else:  # kinematic fallback: the dynamic model is singular as v_x -> 0
            r = v * math.tan(delta_w) / wheelbase
            vy = lr * r
        # --- wheel encoder
        # The logged speed is a low-pass estimate of the encoder's: at rest it
        # decays towards 0 and sits on a floor, never exactly 0 (real log).
        raw = v + (enc_a + enc_b * (v if v > 0 else -v)) * enc[k] if v != 0.0 else 0.0
        v_meas += (raw - v_meas) * (h / enc_tau if h < enc_tau else 1.0)
        if -enc_floor < v_meas < enc_floor:
            v_meas = enc_floor if v_meas >= 0.0 else -enc_floor
        o_vdes[k] = v_des
        o_vx[k] = v_meas
        o_d[k] = d_held
        o_delta[k] = delta_cmd
        o_vcmd[k] = v_cmd
        o_thr[k] = thr
        o_laser[k] = 1.0 if on else 0.0
        o_vy[k] = vy
        o_r[k] = r
    out: dict[str, Any] = {
        "v_des": o_vdes, "v_x": o_vx, "d_obs": o_d, "delta": o_delta, "v_cmd": o_vcmd,
        "throttle": o_thr, "laser": o_laser, "v_y_true": o_vy, "r_true": o_r,
    }  # fmt: skip
    out = {key: np.asarray(val, dtype=float) for key, val in out.items()}
    out["armed"] = np.ones(n)  # a driving run is armed; parked runs: _simulate_parked
    return out


def _ar1(rng: np.random.Generator, n: int, sd: float, phi: float) -> np.ndarray:
    """A stationary AR(1) series of standard deviation ``sd``.

    A plain loop (a few thousand steps): importing scipy.signal for lfilter
    would cost more than the whole simulation.
    """
    e = (rng.standard_normal(n) * sd * math.sqrt(1.0 - phi * phi)).tolist()
    y = rng.standard_normal() * sd  # the state before the first step
    out = []
    for x in e:
        y = x + phi * y
        out.append(y)
    return np.asarray(out)


def _held(times: np.ndarray, values: np.ndarray, t: np.ndarray) -> np.ndarray:
    """``values`` sampled at ``times``, held until the next sample, read at ``t``."""
    i = np.searchsorted(times, t, side="right") - 1
    return values[np.clip(i, 0, values.size - 1)]


def _simulate_parked(
    rng: np.random.Generator, t: np.ndarray, pc: ParkedConfig, cfg: SimConfig, attacked: bool
) -> dict[str, np.ndarray]:
    """One run of a parked, disarmed car at log times ``t`` (from 0) [s].

    Steering: the idle servo's jitter, held between updates; distance: depth
    camera frames on a background, in alternating blinded (0 or empty) and
    clear stretches while ``attacked``.
    """
    n = t.size
    duration = float(t[-1]) + pc.camera_period
    # --- steering: AR(1) updates, some repeated, rare spikes, a start-up transient
    n_up = int(duration / pc.steer_period) + 2
    up_t = (np.arange(n_up) + rng.random()) * pc.steer_period
    slow = pc.steer_sd * math.sqrt(pc.steer_slow)
    fast = pc.steer_sd * math.sqrt(1.0 - pc.steer_slow)
    vals = pc.steer_level + _ar1(rng, n_up, slow, pc.steer_memory)
    vals += fast * rng.standard_normal(n_up)
    spike = rng.random(n_up) < pc.steer_spike_prob
    vals[spike] += rng.choice([-1.0, 1.0], spike.sum()) * pc.steer_spike
    repeat = rng.random(n_up) < pc.steer_skip
    repeat[0] = False
    vals = vals[np.maximum.accumulate(np.where(repeat, 0, np.arange(n_up)))]
    vals = np.clip(vals, -cfg.steering.steer_limit, cfg.steering.steer_limit)
    vals[(up_t >= pc.startup[0]) & (up_t <= pc.startup[1])] = -cfg.steering.steer_limit
    delta = _held(up_t, vals, t)
    # --- attack: alternating blinded / clear stretches; strength wanders slowly
    n_fr = int(duration / pc.camera_period) + 2
    fr_t = (np.arange(n_fr) + rng.random()) * pc.camera_period
    blinded = np.zeros(n_fr, dtype=bool)
    if attacked:
        stretches = _alternating(
            rng, duration, (pc.blinded_median, pc.clear_median),
            (pc.stretch_sigma, pc.stretch_sigma), pc.camera_period, bool(rng.random() < 0.5),
            pc.swing, pc.swing_time,
        )  # fmt: skip
        for a, b in stretches:
            blinded[(fr_t >= a) & (fr_t < b)] = True
    # --- frames: blinded frames alternate runs of 0 and empty; clear frames read the scene
    bg = pc.background + _ar1(rng, n_fr, pc.background_sd, math.exp(-pc.camera_period / 2.0))
    reading = bg + pc.depth_sd * rng.standard_normal(n_fr)
    if attacked:
        short = rng.random(n_fr) < pc.spurious_share
        reading[short] = cfg.camera.depth_min + (bg[short] - cfg.camera.depth_min) * rng.random(
            short.sum()
        )
    reading = np.clip(reading, cfg.camera.depth_min, cfg.camera.depth_max)
    reading[rng.random(n_fr) < pc.depth_empty] = math.nan
    p_leave = (1.0 / pc.zero_run, 1.0 / pc.empty_run)  # chance to switch 0 <-> empty per frame
    u = rng.random(n_fr).tolist()
    empty, prev = False, False
    out = reading.tolist()
    for j, b in enumerate(blinded.tolist()):
        if b:
            empty = (not empty if u[j] < p_leave[int(empty)] else empty) if prev else False
            out[j] = math.nan if empty else 0.0
        prev = b
    frames = np.asarray(out)
    hold = rng.random(n_fr) < pc.camera_hold
    hold[0] = False
    frames = frames[np.maximum.accumulate(np.where(hold, 0, np.arange(n_fr)))]
    d = _held(fr_t, frames, t)
    d[t < fr_t[0]] = frames[0]
    zeros = np.zeros(n)
    return {
        "v_des": zeros, "v_x": zeros, "d_obs": d, "delta": delta, "v_cmd": zeros,
        "throttle": zeros, "laser": _held(fr_t, blinded.astype(float), t),
        "v_y_true": zeros, "r_true": zeros, "armed": zeros.copy(),
    }  # fmt: skip


# --------------------------------------------------------------------------- subsets


def derived_columns(
    v_x: np.ndarray, delta: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``LateralSpeed``, ``YawAngle`` and ``YawRate`` as the released files compute them.

    ``v_y = |v_x tan(delta)|``, ``psi = atan(v_x tan(delta))``,
    ``r[k] = 602.41 (psi[k] - psi[k-1])`` over the whole file (across run
    gaps), with 0 on the first row of all three.

    Parameters
    ----------
    v_x : array_like
        Logged longitudinal speed [m/s].
    delta : array_like
        Logged steering [rad].

    Returns
    -------
    v_y : ndarray
        "Lateral speed" [m/s] (not a physical lateral velocity).
    psi : ndarray
        "Yaw angle" [rad].
    r : ndarray
        "Yaw rate" [rad/s].
    """
    prod = np.asarray(v_x, float) * np.tan(np.asarray(delta, float))
    v_y = np.abs(prod)
    psi = np.arctan(prod)
    if psi.size:
        v_y[0] = 0.0
        psi[0] = 0.0
    r = np.zeros_like(psi)
    r[1:] = YAW_RATE_FACTOR * np.diff(psi)
    return v_y, psi, r


def _check_kind_rows_seed(kind: str, rows: int, seed: int) -> None:
    if kind not in KINDS:
        raise AVPDataError(
            f"unknown subset kind {kind!r}; expected one of {', '.join(KINDS)}", "simulate"
        )
    if isinstance(rows, bool) or not isinstance(rows, (int, np.integer)) or rows < 2:
        raise AVPDataError(
            f"rows for {kind} must be an integer of at least 2, got {rows!r}", "simulate"
        )
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise AVPDataError(f"seed must be a non-negative integer, got {seed!r}", "simulate")


def simulate_subset(
    kind: str, rows: int, seed: int = DEFAULT_SEED, config: SimConfig = SimConfig()
) -> pd.DataFrame:
    """Simulate one subset file: many runs separated by gaps.

    Parameters
    ----------
    kind : {"normal", "attack1", "attack2"}
        ``normal``: cruise, obstacle braking, following and parked runs;
        ``attack1``: laser attack on a driving car; ``attack2``: on a parked,
        disarmed car.
    rows : int
        Number of rows, at least 2.
    seed : int
        Random seed (non-negative). Each kind draws from its own stream, so a
        subset does not depend on the others' sizes.
    config : SimConfig

    Returns
    -------
    pandas.DataFrame
        Columns :data:`COLUMNS` (canonical names, SI units; ``label`` is 0 for
        normal and 1 on every row of an attack subset, like ``DataType``;
        ``laser`` is the per-row ground truth).

    Raises
    ------
    AVPDataError
        Unknown kind, too few rows or a bad seed.
    """
    _check_kind_rows_seed(kind, rows, seed)
    if not isinstance(config, SimConfig):
        raise AVPDataError(f"config must be a SimConfig, got {type(config).__name__}", "simulate")
    rng = np.random.default_rng([int(seed), KINDS.index(kind)])
    cfg = config
    if kind == "attack2":
        return _frame(kind, seed, rows, *_parked_log(rng, rows, cfg))
    w = np.asarray(cfg.clock.dt_weights, float)
    dt_index = rng.choice(len(cfg.clock.dt_choices), size=rows, p=w / w.sum())
    dt = np.asarray(cfg.clock.dt_choices, float)[dt_index]
    mean_dt = float(np.dot(w / w.sum(), cfg.clock.dt_choices))

    parts: list[dict[str, np.ndarray]] = []
    starts: list[int] = []
    k = 0
    # a stream of its own, so that the stratified draws leave the main one in place
    places = _stratified(np.random.default_rng([int(seed), KINDS.index(kind), 1]))
    while k < rows:
        n = int(rng.uniform(*cfg.clock.run_seconds) / mean_dt)
        n = max(2, min(n, rows - k))
        if rows - k - n < 2:  # never leave a 1-row run at the end
            n = rows - k
        if kind == "normal":
            scenario, laser = _scenario_draw(rng, cfg.normal_mix), None
        else:
            scenario, laser = _scenario_draw(rng, cfg.attack1_mix), cfg.laser
        if scenario == "parked":
            tau = np.concatenate([[0.0], np.cumsum(dt[k + 1 : k + n])])
            parts.append(_simulate_parked(rng, tau, cfg.parked, cfg, attacked=False))
        else:
            parts.append(
                _simulate_run(
                    rng, dt[k : k + n], dt_index[k : k + n], scenario, laser, cfg, next(places)
                )
            )
        starts.append(k)
        k += n

    steps = dt.copy()
    steps[0] = 0.0
    for s in starts[1:]:
        steps[s] = rng.uniform(*cfg.clock.gap)
    t = rng.uniform(*cfg.clock.start_time) + np.cumsum(steps)
    t = np.round(t, 4)  # the real log's resolution (0.1 ms)

    col = {c: np.concatenate([p[c] for p in parts]) for c in parts[0]}
    return _frame(kind, seed, rows, t, col)


def _parked_log(
    rng: np.random.Generator, rows: int, cfg: SimConfig
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """One continuous log of an attacked parked car (the real file has no gaps)."""
    pc = cfg.parked
    w = np.asarray(pc.dt_weights, float)
    dt = np.asarray(pc.dt_choices, float)[rng.choice(len(pc.dt_choices), size=rows, p=w / w.sum())]
    dt[0] = 0.0
    t = np.round(np.cumsum(dt), 4)
    return t, _simulate_parked(rng, t, pc, cfg, attacked=True)


def _frame(kind: str, seed: int, rows: int, t: np.ndarray, col: dict) -> pd.DataFrame:
    """The subset's frame in file order from the simulated columns."""
    v_x = col["v_x"]
    delta = col["delta"]
    v_y, psi, r = derived_columns(v_x, delta)
    frame = pd.DataFrame(
        {
            "t": t,
            "armed": col["armed"].astype(np.int8),
            "v_des": col["v_des"],
            "v_x": v_x,
            "v_y": v_y,
            "v": v_x.copy(),  # MeasuredSpeed equals LongitudinalSpeed in the real files
            "d_obs": col["d_obs"],
            "delta": delta,
            "v_cmd": col["v_cmd"],
            "delta_cmd": delta.copy(),  # Steering equals SystemCmdSteering
            "psi": psi,
            "r": r,
            "throttle": col["throttle"],
            "label": np.full(rows, 0 if kind == "normal" else 1, dtype=np.int8),
            "laser": col["laser"].astype(np.int8),
            "v_y_true": col["v_y_true"],
            "r_true": col["r_true"],
        }
    )
    frame.attrs.update(kind=kind, seed=int(seed), sim_version=SIM_VERSION)
    return frame


def _seed(seed: int | None) -> int:
    return DEFAULT_SEED if seed is None else seed


def simulate_dataset(
    seed: int | None = DEFAULT_SEED,
    rows: dict[str, int] | None = None,
    config: SimConfig = SimConfig(),
) -> dict[str, pd.DataFrame]:
    """Simulate the three subsets.

    Parameters
    ----------
    seed : int, optional
        Random seed (default :data:`DEFAULT_SEED`, the bundled data).
    rows : dict, optional
        Rows per kind (default :data:`DEFAULT_ROWS`); missing kinds take the default.
    config : SimConfig

    Returns
    -------
    dict of str to pandas.DataFrame
        By kind, see :func:`simulate_subset`.
    """
    rows = _rows(rows)
    return {kind: simulate_subset(kind, rows[kind], _seed(seed), config) for kind in KINDS}


def _rows(rows: dict[str, int] | None) -> dict[str, int]:
    merged = dict(DEFAULT_ROWS)
    if rows:
        unknown = set(rows) - set(KINDS)
        if unknown:
            raise AVPDataError(
                f"unknown subset kind(s) {sorted(unknown)}; expected {', '.join(KINDS)}", "simulate"
            )
        merged.update(rows)
    return merged


# --------------------------------------------------------------------------- files


def _format(values: np.ndarray, fmt: str) -> list[str]:
    # Held signals repeat most rows, so each distinct value is formatted once.
    unique, inverse = np.unique(values + 0.0, return_inverse=True)  # + 0.0 turns -0.0 into 0.0
    texts = [
        "" if x != x else fmt.format(x) for x in unique.tolist()
    ]  # NaN: empty, as in the real files
    return [texts[i] for i in inverse.ravel().tolist()]


#: Columns the real files write with 9 significant digits (the derived lateral states).
_NINE_DIGITS = frozenset({"v_y", "psi", "r"})


def to_csv_bytes(frame: pd.DataFrame) -> bytes:
    """The CSV text of a simulated frame: real header + extras, CRLF, fixed formats.

    Timestamps with 4 decimals, flags as integers, ``LateralSpeed``,
    ``YawAngle`` and ``YawRate`` with 9 significant digits and other values
    with 6 (as in the real files, whose yaw rate therefore matches
    ``602.41 diff(YawAngle)`` of the written yaw angle on every row); empty
    cells for NaN.
    """
    headers = list(schema.REAL_HEADER) + [str(c.real_header) for c in schema.SIM_COLUMNS]
    cells = []
    for name in COLUMNS:
        values = frame[name].to_numpy()
        if name in ("armed", "label", "laser"):
            cells.append(list(map(str, values.astype(np.int64).tolist())))
        elif name == "t":
            cells.append(_format(values.astype(float), "{:.4f}"))
        elif name in _NINE_DIGITS:
            cells.append(_format(values.astype(float), "{:.9g}"))
        else:
            cells.append(_format(values.astype(float), "{:.6g}"))
    lines = [",".join(headers)]
    lines.extend(",".join(row) for row in zip(*cells, strict=True))
    return ("\r\n".join(lines) + "\r\n").encode("ascii")


def write_dataset(
    out_dir: str | os.PathLike,
    seed: int | None = DEFAULT_SEED,
    rows: dict[str, int] | None = None,
    compress: bool = True,
    config: SimConfig = SimConfig(),
) -> dict[str, Path]:
    """Simulate the three subsets and write them as AVP-format CSV files.

    Same seed, rows and config give the same bytes: gzip members carry no file
    name and a zero modification time.

    Parameters
    ----------
    out_dir : path
        Folder, created when missing.
    seed : int, optional
        Random seed (default :data:`DEFAULT_SEED`).
    rows : dict, optional
        Rows per kind (default :data:`DEFAULT_ROWS`).
    compress : bool
        gzip (``.csv.gz``, :data:`FILE_NAMES`) or plain ``.csv``.
    config : SimConfig

    Returns
    -------
    dict of str to Path
        Written file by kind.

    Raises
    ------
    AVPDataError
        Bad arguments, or the folder cannot be written.
    """
    frames = simulate_dataset(seed, rows, config)
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise AVPDataError(
            f"cannot create output folder {out}: {exc.strerror}", "simulate"
        ) from None
    paths: dict[str, Path] = {}
    for kind, frame in frames.items():
        data = to_csv_bytes(frame)
        name = FILE_NAMES[kind] if compress else FILE_NAMES[kind].removesuffix(".gz")
        path = out / name
        if compress:
            buf = io.BytesIO()
            with gzip.GzipFile(filename="", mode="wb", fileobj=buf, compresslevel=6, mtime=0) as gz:
                gz.write(data)
            data = buf.getvalue()
        try:
            path.write_bytes(data)
        except OSError as exc:
            raise AVPDataError(f"cannot write {path}: {exc.strerror}", "simulate") from None
        paths[kind] = path
    return paths


def config_dict(config: SimConfig = SimConfig()) -> dict:
    """A plain dict of a configuration (for provenance and the data card)."""
    return {f.name: getattr(config, f.name) for f in fields(config)}
