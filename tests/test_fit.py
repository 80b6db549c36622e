"""Sensed logs and the model fit: known answers on simulated logs, errors, one real log.

The simulated logs (:func:`avpviz.sensed.simulate_sensed`) come from the textbook
model with known stiffnesses and a 0.12 s command delay, two files on separate
clocks (commands at ~33 Hz, a gyroscope at ~30 Hz), with noise. The real log
(FrictionMaps, MIT licence, an F1TENTH car) is read from a fetched copy and the
test skips without it; none of its data is committed.
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
import subprocess
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from avpviz import cli, fit, sensed, vehicle
from avpviz.errors import AVPDataError

MAPS = ["time=stamp", "speed=speed", "steering=steering", "yaw_rate=gz"]
TRUTH_A = dataclasses.replace(vehicle.QCAR_PHYSICAL, Cf=40.0, Cr=60.0)  # understeer
TRUTH_B = dataclasses.replace(vehicle.QCAR_PHYSICAL, Cf=25.0, Cr=90.0)


def _tables(files: dict[str, pd.DataFrame]) -> list[pd.DataFrame]:
    out = []
    for name, frame in files.items():
        frame = frame.copy()
        frame.attrs["name"] = name
        out.append(frame)
    return out


def _log(files, maps=MAPS, rate=100.0) -> sensed.SensedLog:
    return sensed.join(_tables(files), [sensed.parse_map(m) for m in maps], rate=rate)


@pytest.fixture(scope="module")
def broken_files(tmp_path_factory) -> tuple[Path, Path]:
    """TRUTH_A, yaw rate in deg/s and sign-flipped, written as two CSV files."""
    files = sensed.simulate_sensed(TRUTH_A, duration=180, seed=1, yaw_unit="deg/s", yaw_sign=-1)
    folder = tmp_path_factory.mktemp("sensed")
    paths = []
    for name, frame in files.items():
        frame.to_csv(folder / name, index=False)
        paths.append(folder / name)
    return paths[0], paths[1]


@pytest.fixture(scope="module")
def broken_fit(broken_files) -> fit.FitResult:
    return fit.fit_sensed(sensed.load_sensed(list(broken_files), MAPS))


@pytest.fixture(scope="module")
def clean_fit() -> fit.FitResult:
    files = sensed.simulate_sensed(TRUTH_B, duration=180, seed=2)
    return fit.fit_sensed(_log(files))


# --------------------------------------------------------------------------- known answers


@pytest.mark.parametrize("which, truth", [("broken", TRUTH_A), ("clean", TRUTH_B)])
@pytest.mark.slow
def test_fit_recovers_delay_and_stiffness(which, truth, broken_fit, clean_fit):
    res = broken_fit if which == "broken" else clean_fit
    assert abs(res.delay - 0.12) < 0.02
    assert res.params.Cf == pytest.approx(truth.Cf, rel=0.10)
    if which == "broken":
        assert res.params.Cr == pytest.approx(truth.Cr, rel=0.10)
    else:
        # strong understeer (Cr 90): Cr is less well pinned down (about 7 % over ten
        # seeds); the fit says so in its standard error, and the truth lies within 3 of them
        assert res.stderr["Cr"] / res.params.Cr < 0.15
        assert abs(res.params.Cr - truth.Cr) < 3 * res.stderr["Cr"]
    # mass, inertia and lengths are given, not fitted
    assert (res.params.m, res.params.Iz, res.params.lf) == (truth.m, truth.Iz, truth.lf)
    assert res.steering_offset == pytest.approx(0.0, abs=0.01)
    assert all(np.isfinite(v) and v > 0 for v in res.stderr.values())


DOCS = Path(__file__).resolve().parents[1] / "docs" / "behaviour.md"


def _docs() -> str:
    return " ".join(DOCS.read_text().split())


def test_docs_known_answer_figures(broken_fit):
    """docs/behaviour.md's known-answer figures are this fit's."""
    r, s, t = broken_fit, broken_fit.stderr, broken_fit.table["free_rmse_r"]
    text = _docs()
    assert (
        f"delay {r.delay:.4f} s, Cf {r.params.Cf:.1f} +/- {s['Cf']:.1f}, Cr {r.params.Cr:.1f} "
        f"+/- {s['Cr']:.1f} N/rad" in text
    )
    corr = r.table.loc["textbook (fitted)", "free_corr_r"]
    assert f"is {t['textbook (fitted)']:.2g} rad/s (correlation {corr:.3f})" in text
    assert f"against {t['kinematic']:.3g} for the kinematic model" in text
    assert f"{t['zero']:.2g} for zero, {t['previous']:.3g} for the" in text
    assert f"and {t['paper (eq. 15)']:.3g} for the paper's model" in text


def test_unit_and_sign_problems_are_caught(broken_fit, clean_fit):
    msgs = " | ".join(broken_fit.problems)
    assert "yaw rate looks like deg/s" in msgs
    assert "yaw rate sign looks flipped" in msgs
    assert clean_fit.problems == []  # a right log is not flagged
    assert 0.5 < clean_fit.kinematic_gain < 1.2


@pytest.mark.parametrize(
    "unit, sign, match",
    [("deg/s", 1, "yaw rate looks like deg/s"), ("rad/s", -1, "yaw rate sign looks flipped")],
)
@pytest.mark.slow
def test_strict_refuses_unit_and_sign(unit, sign, match):
    files = sensed.simulate_sensed(TRUTH_A, duration=40, seed=3, yaw_unit=unit, yaw_sign=sign)
    with pytest.raises(AVPDataError, match=match):
        fit.fit_sensed(_log(files), correct=False)


def test_mapping_fixes_what_the_check_found():
    """Mapped with :deg/s and a '-' the same log has no problem left."""
    files = sensed.simulate_sensed(TRUTH_A, duration=40, seed=3, yaw_unit="deg/s", yaw_sign=-1)
    maps = [*MAPS[:3], "yaw_rate=-gz:deg/s"]
    res = fit.fit_sensed(_log(files, maps), correct=False, window=2.0)
    assert res.problems == []


def test_held_out_table_and_sentence(clean_fit):
    table = clean_fit.table
    assert list(table.index) == list(fit.MODELS)
    assert {"free_rmse_r", "free_corr_r", "step_rmse_r", "step_corr_r"} <= set(table.columns)
    free = table["free_rmse_r"]
    fitted = free["textbook (fitted)"]
    # the fitted model beats every other model in free run, and is near the noise (0.03)
    assert fitted < 0.06
    assert all(fitted < free[m] for m in fit.MODELS[1:])
    assert table.loc["textbook (fitted)", "free_corr_r"] > 0.99
    # the unstable paper model in free run is worse than predicting zero
    assert free["paper (eq. 15)"] > free["zero"]
    s = clean_fit.sentence
    assert s.startswith("On the held-out")
    assert f"textbook (fitted) predicts the yaw rate best in free run (RMSE {fitted:.3g}" in s
    ratio = free["kinematic"] / fitted
    assert f"kinematic {free['kinematic']:.3g} ({ratio:.1f}x)" in s
    assert clean_fit.test_span[0] == pytest.approx(0.7 * 180, abs=1.0)


@pytest.mark.slow
def test_delay_matters():
    """The same fit with the delay held at 0 (max_delay 0) predicts worse: the delay is real."""
    files = sensed.simulate_sensed(TRUTH_B, duration=60, seed=4)
    log = _log(files)
    with_delay = fit.fit_sensed(log, window=2.0)
    without = fit.fit_sensed(log, window=2.0, max_delay=0.0)
    assert without.delay == 0.0
    free = "free_rmse_r"
    assert (
        with_delay.table.loc["textbook (fitted)", free]
        < 0.5 * without.table.loc["textbook (fitted)", free]
    )


def test_lateral_speed_is_judged_where_sensed():
    files = sensed.simulate_sensed(TRUTH_B, duration=40, seed=5)
    # a lateral speed from the kinematic relation, on the command clock (a stand-in sensor)
    cmd = files["commands.csv"]
    cmd["vy"] = TRUTH_B.lr * cmd["speed"] * np.tan(cmd["steering"]) / TRUTH_B.wheelbase
    res = fit.fit_sensed(_log(files, [*MAPS, "lateral_speed=vy"]), window=2.0)
    assert "free_rmse_v_y" in res.table and "step_corr_v_y" in res.table
    assert np.isfinite(res.table["free_rmse_v_y"]).all()


def test_free_runs_for_the_chart(clean_fit):
    runs = clean_fit.free_runs
    assert {"t", "r", "window", *fit.MODELS} <= set(runs.columns)
    assert runs["t"].min() >= clean_fit.test_span[0] - 1e-9
    # each window starts from the measured yaw rate
    starts = runs.groupby("window").head(1)
    assert np.allclose(starts["textbook (fitted)"], starts["r"])


# --------------------------------------------------------------------------- mapping and joining


def test_parse_map():
    m = sensed.parse_map("yaw_rate=-gz:deg/s")
    assert (m.role, m.column, m.unit, m.sign) == ("yaw_rate", "gz", "deg/s", -1)
    assert m.factor == pytest.approx(-np.pi / 180)
    t = sensed.parse_map("time=s+ns")
    assert (t.column, t.ns_column) == ("s", "ns")
    assert sensed.parse_map("speed=v:km/h").factor == pytest.approx(1 / 3.6)
    assert sensed.parse_map("YawRate=wz").role == "yaw_rate"


@pytest.mark.parametrize(
    "spec, match",
    [
        ("gz", "wants ROLE=COLUMN"),
        ("pitch=gz", "unknown role 'pitch'"),
        ("yaw_rate=gz:furlongs", "unknown unit 'furlongs'"),
        ("yaw_rate=gz:km/h", "does not fit role yaw_rate"),
        ("time=-t", "cannot be negated"),
        ("speed=", "column name is empty"),
    ],
)
def test_parse_map_errors(spec, match):
    with pytest.raises(AVPDataError, match=match):
        sensed.parse_map(spec)


def test_guess_maps_from_headers():
    tables = [
        ("a.csv", ["Time [ms]", "Speed (km/h)", "Steering angle [deg]"]),
        ("b.csv", ["s", "ns", "Yaw rate [deg/s]"]),
    ]
    got = {m.role: m for m in sensed.guess_maps(tables) if m.role != "time"}
    times = [m for m in sensed.guess_maps(tables) if m.role == "time"]
    assert [(m.column, m.unit, m.ns_column) for m in times] == [
        ("Time [ms]", "ms", None),
        ("s", "s", "ns"),
    ]
    assert (got["speed"].column, got["speed"].unit) == ("Speed (km/h)", "km/h")
    assert (got["steering"].column, got["steering"].unit) == ("Steering angle [deg]", "deg")
    assert (got["yaw_rate"].column, got["yaw_rate"].unit) == ("Yaw rate [deg/s]", "deg/s")


def _two(cmd_t, imu_t, steer, gz):
    a = pd.DataFrame({"stamp": cmd_t, "speed": np.ones(len(cmd_t)), "steering": steer})
    b = pd.DataFrame({"clock": imu_t, "gz": gz})
    a.attrs["name"], b.attrs["name"] = "cmd.csv", "imu.csv"
    return [a, b]


def test_join_holds_commands_and_interpolates_measurements():
    cmd_t = np.arange(0.0, 3.01, 0.25) + 0.02  # 20 ms after the grid times
    imu_t = np.array([0.0, 0.25, 3.0])
    steer = np.where((cmd_t >= 1.0) & (cmd_t < 2.0), 0.2, 0.0)
    tables = _two(cmd_t, imu_t, steer, [0.0, 0.5, 0.5])
    maps = [sensed.parse_map(m) for m in ("time=stamp", "time=clock", *MAPS[1:])]
    log = sensed.join(tables, maps, rate=10.0)
    f = log.frame
    assert log.rate == 10.0 and len(f) == 30  # the span all files share: 0.02-2.92 s
    # the command sent at 1.02 s is in force from the grid time nearest to it (1.02)
    assert f.loc[f["t"].round(3) == 0.9, "delta"].item() == 0.0
    assert f.loc[f["t"].round(3) == 1.0, "delta"].item() == 0.2
    assert f.loc[f["t"].round(3) == 1.9, "delta"].item() == 0.2
    assert f.loc[f["t"].round(3) == 2.0, "delta"].item() == 0.0
    # linear interpolation between the gyroscope's samples; a 2.75 s gap is left empty
    assert f.loc[f["t"].round(3) == 0.1, "r"].item() == pytest.approx(0.5 * 0.12 / 0.25)
    assert np.isnan(f.loc[f["t"].round(3) == 1.0, "r"].item())
    assert "10 Hz grid" in log.describe()
    assert list(log.samples["r"]["x"]) == [0.5]  # the samples inside the span


def test_join_errors():
    tables = _two(np.arange(5.0), np.arange(5.0), np.zeros(5), np.zeros(5))
    ok = [sensed.parse_map(m) for m in ("time=stamp", "time=clock", *MAPS[1:])]
    cases = [
        (ok[:3] + ok[4:], "map the role steering"),
        (ok + [sensed.parse_map("speed=gz")], "role speed is mapped twice"),
        ([*ok[:2], *ok[2:4], sensed.parse_map("yaw_rate=wz")], "no file has the column 'wz'"),
        ([ok[0], *ok[2:]], r"imu.csv: has none of the mapped time columns \('stamp'\)"),
    ]
    for maps, match in cases:
        with pytest.raises(AVPDataError, match=match):
            sensed.join(tables, maps)
    late = _two(np.arange(5.0), 1e9 + np.arange(5.0), np.zeros(5), np.zeros(5))
    with pytest.raises(AVPDataError, match="times do not overlap"):
        sensed.join(late, ok)
    with pytest.raises(AVPDataError, match="grid rate must be above 0"):
        sensed.join(tables, ok, rate=0)
    with pytest.raises(AVPDataError, match="no files given"):
        sensed.join([], ok)
    few = _two(np.arange(5.0), np.arange(5.0), np.zeros(5), [np.nan] * 4 + [1.0])
    with pytest.raises(AVPDataError, match="fewer than two numeric samples"):
        sensed.join(few, ok)


def test_read_table_errors(tmp_path):
    (tmp_path / "empty.csv").write_text("")
    (tmp_path / "one.csv").write_text("a,b\n1,2\n")
    with pytest.raises(AVPDataError, match="empty.csv: file is empty"):
        sensed.read_table(tmp_path / "empty.csv")
    with pytest.raises(AVPDataError, match="fewer than two rows"):
        sensed.read_table(tmp_path / "one.csv")
    with pytest.raises(AVPDataError, match="file not found"):
        sensed.read_table(tmp_path / "nope.csv")


def test_fit_errors():
    files = sensed.simulate_sensed(TRUTH_A, duration=40, seed=6)
    log = _log(files)
    with pytest.raises(AVPDataError, match="train must be a number"):
        fit.fit_sensed(log, train=1.5)
    with pytest.raises(AVPDataError, match="needs a SensedLog"):
        fit.fit_sensed(log.frame)
    noise = {k: v.copy() for k, v in files.items()}
    noise["imu.csv"]["gz"] = np.random.default_rng(0).standard_normal(len(noise["imu.csv"]))
    with pytest.raises(AVPDataError, match="does not follow v tan"):
        fit.fit_sensed(_log(noise))
    deg = {k: v.copy() for k, v in files.items()}
    deg["commands.csv"]["steering"] = np.degrees(deg["commands.csv"]["steering"])
    with pytest.raises(
        AVPDataError, match=r"only 0.0\d+ x v tan\(delta\)/L: is the steering in deg"
    ):
        fit.fit_sensed(_log(deg))  # a steering in deg read as rad
    assert fit.fit_sensed(_log(deg, [*MAPS[:2], "steering=steering:deg", MAPS[3]])).problems == []
    slow = {k: v.copy() for k, v in files.items()}
    slow["commands.csv"]["speed"] = 0.1
    with pytest.raises(AVPDataError, match="moving samples"):
        fit.fit_sensed(_log(slow))
    with pytest.raises(AVPDataError, match="fewer than two 30 s windows"):
        fit.fit_sensed(log, window=30.0)


# --------------------------------------------------------------------------- CLI


def test_cli_fit_json(broken_files, capsys):
    args = ["fit", *map(str, broken_files), *sum((["--map", m] for m in MAPS), []), "--json"]
    assert cli.main(args) == 0
    out = json.loads(capsys.readouterr().out)
    assert abs(out["delay"] - 0.12) < 0.02
    assert out["params"]["Cf"] == pytest.approx(40.0, rel=0.1)
    assert any("deg/s" in p for p in out["problems"])
    assert set(out["table"]) == set(fit.MODELS)


@pytest.mark.slow
def test_cli_fit_text_and_errors(broken_files, capsys):
    assert cli.main(["fit", *map(str, broken_files)]) == 0  # mapping guessed
    text = capsys.readouterr().out
    assert "mapping guessed from the headers" in text
    assert "PROBLEM: yaw rate looks like deg/s" in text
    assert "textbook (fitted)" in text and "On the held-out" in text
    assert cli.main(["fit", *map(str, broken_files), "--strict"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("avpviz fit: yaw rate looks like deg/s") and "\n" not in err
    assert cli.main(["fit", str(broken_files[1]), "--map", "yaw_rate=gz"]) == 2
    assert "map the roles time, speed, steering" in capsys.readouterr().err


# --------------------------------------------------------------------------- a real log

#: FrictionMaps (github.com/AhmadAmine998/FrictionMaps, MIT licence): an F1TENTH car's
#: logs, steering commands and a VESC IMU in separate files. Read from a fetched copy:
#: $AVPVIZ_FRICTIONMAPS (a checkout or the bare mirror), never committed.
FRICTIONMAPS = Path(
    os.environ.get("AVPVIZ_FRICTIONMAPS", "/work/.mirror/AhmadAmine998+FrictionMaps/repo")
)
#: The log authors' own vehicle (stateEstimator.py defaults): 3.3325 kg, 0.0687 kg m^2,
#: wheelbase 0.32 m split 35:65.
F1TENTH = dataclasses.replace(vehicle.QCAR_PHYSICAL, m=3.3325, Iz=0.0687, lf=0.112, lr=0.208)


def _real_file(session: str, name: str) -> bytes:
    checkout = FRICTIONMAPS / "DataSets" / session / name
    if checkout.is_file():
        return checkout.read_bytes()
    try:
        return subprocess.run(
            ["git", "--git-dir", str(FRICTIONMAPS), "show", f"HEAD:DataSets/{session}/{name}"],
            capture_output=True,
            check=True,
            timeout=30,
        ).stdout
    except (OSError, subprocess.SubprocessError):
        pytest.skip(f"FrictionMaps logs not present at {FRICTIONMAPS}")
        raise  # unreachable


def _real_fit(session: str) -> fit.FitResult:
    names = ("commandData.csv", "imuData.csv", "odomData.csv")
    log = sensed.load_sensed(
        [_real_file(session, n) for n in names],
        ["time=s+ns", "speed=vx", "steering=delta", "yaw_rate=wz"],
        names=names,
    )
    return fit.fit_sensed(log, F1TENTH, window=2.0)


@pytest.mark.parametrize("session", ["DS1", "DS2", "DS4", "DS5"])
def test_real_f1tenth_sessions(session):
    """docs/behaviour.md: deg/s found on every session (gain 28-51), the fitted model best."""
    res = _real_fit(session)
    (problem,) = [p for p in res.problems if "yaw rate looks like deg/s" in p]
    gain = float(re.search(r"gain ([0-9.]+) against", problem).group(1))
    assert 28 <= gain <= 52
    assert res.table["free_rmse_r"].idxmin() == "textbook (fitted)"


def test_real_f1tenth_log():
    res = _real_fit("DS3")
    # the README says rad/s; the numbers are deg/s, and the check says so
    (problem,) = [p for p in res.problems if "yaw rate looks like deg/s" in p]
    assert 28 <= float(re.search(r"gain ([0-9.]+) against", problem).group(1)) <= 52
    free = res.table["free_rmse_r"]
    assert free.idxmin() == "textbook (fitted)"
    assert res.table.loc["textbook (fitted)", "free_corr_r"] > 0.95
    assert res.table.loc["paper (eq. 15)", "free_corr_r"] < 0.5
    assert 0.02 < res.delay < 0.2
    # docs/behaviour.md's figures for this log
    t, c = res.table["free_rmse_r"], res.table["free_corr_r"]
    text = _docs()
    assert (
        f"the fit gives delay {res.delay:.3f} s (cross-correlation alone: {res.delay_xcorr:.2f} s"
        in text
    )
    assert f"Cf {res.params.Cf:.0f} +/- {res.stderr['Cf']:.0f}" in text
    assert f"Cr {res.params.Cr:.0f} +/- {res.stderr['Cr']:.0f} N/rad" in text
    assert (
        f"RMSE {t['textbook (fitted)']:.3g} rad/s and correlation {c['textbook (fitted)']:.3f}"
        in text
    )
    assert f"the kinematic model {t['kinematic']:.2g} rad/s, zero {t['zero']:.3g}" in text
    assert (
        f"paper's model {t['paper (eq. 15)']:.3g} with correlation {c['paper (eq. 15)']:.2f}"
        in text
    )


# --------------------------------------------------------------------------- physics features


def test_physics_features_use_fitted_params(clean_fit):
    from conftest import synthetic_log

    from avpviz.features import build_features

    frame = synthetic_log(400)
    preset = build_features(frame, "physics")
    fitted = build_features(frame, "physics", params=clean_fit)
    assert preset.vehicle.startswith("preset QCAR_PHYSICAL")
    assert fitted.vehicle.startswith(f"fitted on a sensed log (Cf {clean_fit.params.Cf:.1f}")
    assert "delay" in fitted.vehicle and "not applied" in fitted.vehicle
    # the residual columns change with the parameters; the other columns do not
    res = preset.names.index("res_r")
    assert not np.allclose(preset.X[:, res], fitted.X[:, res])
    d_jump = preset.names.index(f"d_jump_{60}")
    assert np.array_equal(preset.X[:, d_jump], fitted.X[:, d_jump])
    # the same parameters given directly give the same features
    direct = build_features(frame, "physics", params=clean_fit.params)
    assert np.array_equal(direct.X, fitted.X)
    assert build_features(frame, "paper").vehicle == ""
    with pytest.raises(AVPDataError, match="params must be a VehicleParams or a fit result"):
        build_features(frame, "physics", params={"Cf": 1})


@pytest.mark.slow
def test_steering_gain_and_offset_known_answer():
    """A servo that turns the wheels 0.8 x the command + 0.02 rad: fitted with the gain on,
    and reported (a stiffness at its bound) with it off."""
    files = sensed.simulate_sensed(TRUTH_A, duration=120, seed=8, steer_gain=0.8, steer_offset=0.02)
    log = _log(files)
    res = fit.fit_sensed(log, steering_gain=True)
    assert res.steering_gain == pytest.approx(0.8, rel=0.03)
    assert res.steering_offset == pytest.approx(0.02, abs=0.003)
    assert res.params.Cf == pytest.approx(TRUTH_A.Cf, rel=0.10)
    assert res.params.Cr == pytest.approx(TRUTH_A.Cr, rel=0.10)
    assert not any(p.startswith("fit:") for p in res.problems)
    without = fit.fit_sensed(log, window=2.0)
    notes = [p for p in without.problems if p.startswith("fit:")]
    assert notes and all("steering gain" in p for p in notes)
    assert any("Cr is poorly pinned down" in p or "Cr ran to its upper bound" in p for p in notes)


def test_metrics_count_an_overflowed_prediction():
    """A free run that overflowed is not dropped from the RMSE (it would look better)."""
    meas = np.array([0.0, 1.0, 2.0, 3.0])
    assert fit._metrics(np.array([0.0, 1.0, 2.0, np.inf]), meas)[0] == np.inf
    assert fit._metrics(np.array([0.0, 1.0, 2.0, np.nan]), meas)[0] == 0.0  # no prediction
