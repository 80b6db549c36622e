"""Simulator: physics invariants, file format, determinism, bundled data, separability."""

from __future__ import annotations

import dataclasses
import gzip
import re
import zlib
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from avpviz import realism, schema, simulate, vehicle
from avpviz.dataset import read_log
from avpviz.errors import AVPDataError

REPO = Path(__file__).resolve().parents[1]
DATA = REPO / "data"
SMALL = {"normal": 6000, "attack1": 4000, "attack2": 3000}


@pytest.fixture(scope="module")
def small() -> dict[str, pd.DataFrame]:
    return simulate.simulate_dataset(seed=7, rows=SMALL)


# --------------------------------------------------------------------------- shape, columns


@pytest.mark.parametrize("kind", simulate.KINDS)
def test_rows_and_columns(small, kind):
    frame = small[kind]
    assert len(frame) == SMALL[kind]
    assert tuple(frame.columns) == simulate.COLUMNS
    assert set(schema.CANONICAL) <= set(frame.columns)


def test_labels_are_per_file_and_laser_only_in_attack_files(small):
    assert (small["normal"]["label"] == 0).all()
    assert (small["normal"]["laser"] == 0).all()
    for kind in ("attack1", "attack2"):
        frame = small[kind]
        assert (frame["label"] == 1).all()
        laser = frame["laser"]
        # laser-off stretches too, like the real experiment
        assert 0.2 < laser.mean() < 0.98


def test_parked_attack_is_disarmed_and_still(small):
    frame = small["attack2"]
    assert (frame["armed"] == 0).all()
    for col in ("v_x", "v", "v_des", "v_cmd", "throttle", "psi", "r", "v_y"):
        assert (frame[col] == 0).all(), col


def test_normal_mix_is_a_switchable_assumption(small):
    # default (the paper's list): every normal run drives, so ArmDisarm 0 only
    # occurs in the parked attack subset; that finding rests on the mix
    assert simulate.SimConfig().normal_mix == simulate.NORMAL_MIXES["paper"]
    assert (small["normal"]["armed"] == 1).all()
    cfg = simulate.SimConfig(normal_mix=simulate.NORMAL_MIXES["with-parked"])
    normal = simulate.simulate_subset("normal", 20000, seed=7, config=cfg)
    assert 0 < normal["armed"].mean() < 1
    parked = normal[normal["armed"] == 0]
    # a parked normal car: still, steering jitters (not exactly 0), camera not attacked
    assert (parked[["v_x", "throttle", "v_cmd"]] == 0).all().all()
    assert (parked["delta"] != 0).mean() > 0.99
    assert (parked["laser"] == 0).all()
    assert (parked["d_obs"] > 0).mean() > 0.95


@pytest.mark.slow
def test_cli_normal_mix(tmp_path):
    from avpviz import cli

    # the paper's 45,001 normal rows: about 18 runs, so some of them park (35 % each)
    rows = ["--normal-rows", "45001", "--attack1-rows", "100", "--attack2-rows", "100"]
    assert cli.main(["simulate", "--out", str(tmp_path), "--normal-mix", "with-parked", *rows]) == 0
    normal = read_log(tmp_path / simulate.FILE_NAMES["normal"])
    assert 0 < normal["armed"].mean() < 1


def test_no_exact_zero_speed_or_throttle_while_armed(small):
    # the real moving file never logs an exact 0 speed or throttle (filtered encoder)
    for kind in ("normal", "attack1"):
        frame = small[kind]
        assert (frame["v_x"] == 0).mean() < 0.001, kind
        assert (frame["throttle"] == 0).mean() < 0.001, kind


# --------------------------------------------------------------------------- physics


@pytest.mark.parametrize("kind", simulate.KINDS)
def test_speed_and_steering_bounds(small, kind):
    frame = small[kind]
    assert frame["v_x"].between(-0.5, 2.1).all()
    assert frame["delta"].abs().max() <= 0.5
    cfg = simulate.SimConfig()
    assert frame["throttle"].between(*cfg.drive.throttle_range).all()


@pytest.fixture(scope="module")
def big_normal() -> pd.DataFrame:
    return simulate.simulate_subset("normal", 20000, seed=3)


def test_steering_is_clipped_at_half_a_radian(big_normal):
    frame = big_normal
    assert frame["delta"].abs().max() == pytest.approx(0.5)


@pytest.mark.parametrize("kind", simulate.KINDS)
def test_released_conventions(small, kind):
    frame = small[kind]
    assert (frame["v"] == frame["v_x"]).all()
    assert (frame["delta_cmd"] == frame["delta"]).all()
    prod = frame["v_x"] * np.tan(frame["delta"])
    np.testing.assert_allclose(frame["v_y"].iloc[1:], np.abs(prod).iloc[1:], rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(
        frame["psi"].iloc[1:], np.arctan(prod).iloc[1:], rtol=1e-12, atol=1e-15
    )
    np.testing.assert_allclose(
        frame["r"].iloc[1:], 602.41 * np.diff(frame["psi"]), rtol=1e-12, atol=1e-12
    )
    assert frame[["v_y", "psi", "r"]].iloc[0].tolist() == [0.0, 0.0, 0.0]


def test_speed_command_is_gated_by_a_valid_distance(small):
    for kind in ("normal", "attack1"):
        frame = small[kind]
        frame = frame[frame["armed"] == 1]  # disarmed: no command at all
        d = frame["d_obs"].to_numpy()
        assert (frame["v_cmd"].to_numpy()[d == 0] == 0).all()
        assert (frame["v_cmd"].to_numpy()[d > 0] > 0).all()


def test_valid_distances_lie_in_the_camera_window(small):
    cfg = simulate.SimConfig()
    for frame in small.values():
        d = frame["d_obs"].to_numpy()
        valid = d[d > 0]
        assert valid.size
        assert valid.min() >= cfg.camera.depth_min and valid.max() <= cfg.camera.depth_max


def test_signals_hold_between_sensor_updates(small):
    frame = small["normal"]
    run = read_log_runs(frame)
    t = frame["t"].to_numpy()
    for col, period in (("delta", 0.0084), ("d_obs", 0.010)):
        x = np.nan_to_num(frame[col].to_numpy(), nan=-1.0)
        change = np.flatnonzero((np.diff(x) != 0) & (np.diff(run) == 0)) + 1
        gaps = np.diff(t[change])[np.diff(run[change]) == 0]
        # never faster than the sensor (within one log step of jitter)
        assert gaps.min() >= period - 0.0021, col
        assert np.median(gaps) == pytest.approx(period, abs=0.002), col


def read_log_runs(frame: pd.DataFrame) -> np.ndarray:
    from avpviz.dataset import segment_runs

    return segment_runs(frame["t"].to_numpy())


def test_true_lateral_states_follow_the_kinematic_limit_when_slow(small):
    frame = small["normal"]
    cfg = simulate.SimConfig()
    # Well below the dynamic model's range the simulator uses the kinematic
    # model with the road-wheel angle: v_y = lr r exactly. The logged speed
    # lags the true one (a filtered estimate), so "slow" is judged with margin.
    slow = (frame["v_x"].abs() > 0.01) & (frame["v_x"].abs() < cfg.drive.kinematic_below * 0.3)
    assert slow.sum() > 50
    kin = np.isclose(
        frame.loc[slow, "v_y_true"],
        cfg.params.lr * frame.loc[slow, "r_true"],
        rtol=1e-9,
        atol=1e-12,
    )
    assert kin.mean() > 0.95
    # at rest the true states are zero (the logged speed only decays)
    rest = frame["v_x"].abs() < 1e-9
    assert rest.any()
    assert (frame.loc[rest, "r_true"] == 0).all()
    assert (frame.loc[rest, "v_y_true"] == 0).all()


def test_true_yaw_rate_is_near_the_steady_state_when_cruising(big_normal):
    frame = big_normal
    params = simulate.SimConfig().params
    fast = frame["v_x"] > 1.0
    assert fast.sum() > 100
    # Cornering at ~1 m/s the dynamic model's yaw rate is about v tan(delta)/L
    # (neutral steer, small slip); a sign or scale error would break this.
    kin = frame.loc[fast, "v_x"] * np.tan(frame.loc[fast, "delta"]) / params.wheelbase
    corr = np.corrcoef(kin, frame.loc[fast, "r_true"])[0, 1]
    assert corr > 0.8


def test_dynamic_states_use_the_exact_discretisation():
    # One step of the simulator's lookup table equals vehicle.discretize.
    cfg = simulate.SimConfig()
    table, v_lo, step = simulate._lateral_lists(
        cfg.params, tuple(cfg.clock.dt_choices), cfg.drive.kinematic_below
    )
    A, B = vehicle.state_space(cfg.params, v_lo + 50 * step, convention="textbook")
    Ad, Bd = vehicle.discretize(A, B, cfg.clock.dt_choices[2])
    np.testing.assert_allclose(table[2][50], [*Ad.ravel(), *Bd], rtol=1e-12)


def test_attack_blinds_the_camera():
    frame = simulate.simulate_subset("attack1", 8000, seed=11)
    on = frame["laser"] == 1
    no_reading = ~(frame["d_obs"] > 0)
    assert no_reading[on].mean() > no_reading[~on].mean() + 0.3


@pytest.mark.parametrize("seed", [3, 11, 21])
def test_dropouts_are_flickers_or_dark_spells(seed):
    # Real moving file: 9 % of its 0/empty stretches last one frame, and the
    # 16 of 80 that last 0.3 s or more hold 87 % of the 0/empty time. The
    # simulator 2.1 made one-frame dropouts the commonest (median 10-20 ms).
    frame = simulate.simulate_subset("attack1", 16119, seed=seed)
    g = realism._Log(frame)
    stretches = realism._stretches(g, g.no_d & (frame["laser"].to_numpy() == 1))
    assert stretches.size > 30
    assert np.mean(stretches < 0.015) < 0.2
    long = stretches >= 0.3
    assert long.sum() >= 3 and stretches[long].sum() > 0.7 * stretches.sum()


def test_steering_level_holds_over_a_second():
    # Slow wander plus white jitter: the real steering's rank autocorrelation
    # at 1 s is 0.63; 2.1's fast AR(1) jitter (memory 0.97, no white part) lost
    # the level within a second, with the same update size. On a track of one
    # curvature only the jitter moves the steering.
    def acf_1s(steering: simulate.SteeringConfig) -> tuple[float, float]:
        config = simulate.SimConfig(steering=dataclasses.replace(steering, track=((1.0, 0.17),)))
        frame = simulate.simulate_subset("attack1", 16119, seed=3, config=config)
        steps = np.abs(np.diff(frame["delta"].to_numpy()))
        acf = realism._acf(frame["delta"].to_numpy(), realism._Log(frame).run, 600)
        return acf, float(np.median(steps[steps > 0]))

    new, new_step = acf_1s(simulate.SteeringConfig())
    old, old_step = acf_1s(
        simulate.SteeringConfig(steer_memory=0.97, steer_noise=0.01, steer_white=0.0)
    )
    assert new > old + 0.2
    assert 0.5 < new_step / old_step < 2.0  # real update size 7 mrad either way


def test_a_blinded_car_at_rest_stays_blinded():
    # The aim holds on a still car (LaserConfig.rest_hold): under attack, a valid
    # reading is far rarer at rest than while moving (real file: 1 % against 41 %).
    frame = simulate.simulate_subset("attack1", 16119, seed=3)
    on = frame["laser"] == 1
    rest = on & (frame["v_x"].abs() < 0.01)
    moving = on & (frame["v_x"].abs() > 0.05)
    valid = frame["d_obs"] > 0
    assert rest.sum() > 1000 and moving.sum() > 1000
    assert valid[rest].mean() < 0.5 * valid[moving].mean()
    held = simulate.SimConfig(laser=simulate.LaserConfig(rest_hold=0.0))
    free = simulate.simulate_subset("attack1", 16119, seed=3, config=held)
    rest_free = (free["laser"] == 1) & (free["v_x"].abs() < 0.01)
    assert (free["d_obs"] > 0)[rest_free].mean() > valid[rest].mean()


def test_a_stopped_car_holds_a_negative_throttle():
    # The integrator resets only when the command drops on a moving car
    # (DriveConfig.reset_speed), so a blink of the camera at rest does not zero
    # the small negative throttle a stop leaves (real: below -0.001 on 96 % of rows at rest).
    frame = simulate.simulate_subset("attack1", 16119, seed=3)
    rest = frame["v_x"].abs() < 0.01
    assert (frame["throttle"][rest] < -1e-3).mean() > 0.6


def test_moving_attack_runs_drive_at_the_measured_set_speed():
    frame = simulate.simulate_subset("attack1", 16119, seed=3)
    assert frame["v_cmd"].max() == pytest.approx(1.75)
    assert frame["v_cmd"].max() <= max(simulate.DriveConfig().attack_speeds)


def test_written_yaw_rate_is_the_step_of_the_written_yaw_angle(tmp_path):
    # As in the real files: LateralSpeed, YawAngle and YawRate carry 9 significant
    # digits, so r = 602.41 diff(psi) holds on the written rows, and the audit
    # reads the lateral states as computed.
    from avpviz.dataset import derived_findings

    paths = simulate.write_dataset(tmp_path, seed=7, rows={"normal": 6000, "attack1": 5000})
    for kind in ("normal", "attack1"):
        frame = read_log(paths[kind])
        steps = vehicle.yaw_rate_steps(frame["psi"], frame["r"])
        assert steps["share"] == 1.0
        assert derived_findings(frame)["computed"]
    sim = simulate.simulate_subset("attack1", 5000, seed=7)
    cells = gzip.decompress(paths["attack1"].read_bytes()).split(b"\r\n")[1000].decode().split(",")
    assert cells[schema.REAL_HEADER.index("YawAngle (rad)")] == f"{sim['psi'][999] + 0.0:.9g}"
    assert cells[schema.REAL_HEADER.index("YawRate (rad/s)")] == f"{sim['r'][999] + 0.0:.9g}"
    assert (
        cells[schema.REAL_HEADER.index("LongitudinalSpeed (m/s)")] == f"{sim['v_x'][999] + 0.0:.6g}"
    )


def test_parked_attack_is_one_continuous_log(small):
    # like the real AVP-Abnormal-Dataset-2.csv: no gaps, steps of 1.6 or 1.7 ms only
    frame = small["attack2"]
    assert read_log_runs(frame).max() == 0
    steps = np.round(np.diff(frame["t"].to_numpy()), 4)
    assert set(np.unique(steps)) <= {0.0016, 0.0017}


def test_runs_are_separated_by_gaps(small):
    for kind in ("normal", "attack1"):
        frame = small[kind]
        runs = read_log_runs(frame)
        assert runs.max() >= 1, kind
        gaps = np.diff(frame["t"].to_numpy())[np.diff(runs) != 0]
        assert gaps.min() >= simulate.SimConfig().clock.gap[0]


# --------------------------------------------------------------------------- determinism


def test_same_seed_same_rows_different_seed_different_rows():
    a = simulate.simulate_subset("attack1", 3000, seed=5)
    b = simulate.simulate_subset("attack1", 3000, seed=5)
    c = simulate.simulate_subset("attack1", 3000, seed=6)
    pd.testing.assert_frame_equal(a, b)
    assert not a["v_x"].equals(c["v_x"])


def test_subset_does_not_depend_on_the_other_sizes():
    a = simulate.simulate_dataset(seed=5, rows={"normal": 2000, "attack1": 2000, "attack2": 2000})
    b = simulate.simulate_dataset(seed=5, rows={"normal": 3000, "attack1": 2000, "attack2": 500})
    pd.testing.assert_frame_equal(a["attack1"], b["attack1"])


def test_seed_none_is_the_default_seed(tmp_path):
    a = simulate.write_dataset(
        tmp_path / "a", seed=None, rows={"normal": 500, "attack1": 500, "attack2": 500}
    )
    b = simulate.write_dataset(
        tmp_path / "b",
        seed=simulate.DEFAULT_SEED,
        rows={"normal": 500, "attack1": 500, "attack2": 500},
    )
    for kind in simulate.KINDS:
        assert a[kind].read_bytes() == b[kind].read_bytes()


# --------------------------------------------------------------------------- files


@pytest.mark.slow
def test_written_files_read_back_like_real_ones(tmp_path):
    rows = {"normal": 6000, "attack1": 5000, "attack2": 5000}
    paths = simulate.write_dataset(tmp_path, seed=7, rows=rows)
    for kind, path in paths.items():
        assert path.name == simulate.FILE_NAMES[kind]
        assert not re.fullmatch(r"AVP-.*Dataset.*\.csv", path.name)
        raw = gzip.decompress(path.read_bytes())
        header = raw.split(b"\r\n", 1)[0].decode()
        assert header.split(",")[: len(schema.REAL_HEADER)] == list(schema.REAL_HEADER)
        assert header.split(",")[len(schema.REAL_HEADER) :] == ["laser", "v_y_true", "r_true"]
        frame = read_log(path)
        assert len(frame) == rows[kind]
        assert frame["run"].max() >= (0 if kind == "attack2" else 1)
        sim = simulate.simulate_subset(kind, rows[kind], seed=7)
        np.testing.assert_allclose(frame["v_x"], sim["v_x"], rtol=1e-5, atol=1e-9)
        np.testing.assert_array_equal(frame["laser"], sim["laser"])
        # empty cells where the camera gave no reading
        assert np.isnan(frame["d_obs"]).sum() == np.isnan(sim["d_obs"]).sum()


def test_gzip_header_has_no_name_or_time(tmp_path):
    paths = simulate.write_dataset(tmp_path, rows={"normal": 300, "attack1": 300, "attack2": 300})
    data = paths["normal"].read_bytes()
    assert data[:2] == b"\x1f\x8b"
    assert data[4:8] == b"\x00\x00\x00\x00"  # mtime 0
    assert data[3] & 0x08 == 0  # no FNAME


def test_plain_csv_when_not_compressed(tmp_path):
    paths = simulate.write_dataset(
        tmp_path, rows={"normal": 300, "attack1": 300, "attack2": 300}, compress=False
    )
    for kind, path in paths.items():
        assert path.name == simulate.FILE_NAMES[kind].removesuffix(".gz")
        assert path.read_bytes().startswith(b"Timestamp (s),ArmDisarm,")


@pytest.mark.slow
def test_bundled_data_regenerates_byte_for_byte(tmp_path):
    paths = simulate.write_dataset(tmp_path, seed=simulate.DEFAULT_SEED)
    for kind, path in paths.items():
        shipped = (DATA / simulate.FILE_NAMES[kind]).read_bytes()
        # The CSV text is the contract; the gzip bytes also depend on the zlib build
        # (data/ was written with zlib 1.2.13; zlib-ng compresses differently).
        assert gzip.decompress(path.read_bytes()) == gzip.decompress(shipped), kind
        assert path.read_bytes() == shipped, (
            f"{kind}: same CSV but different gzip bytes with zlib {zlib.ZLIB_RUNTIME_VERSION}"
        )


def test_data_card_names_the_seed_and_version():
    card = DATA / "DATA.md"
    text = card.read_text()
    assert f"avpviz simulate --out data --seed {simulate.DEFAULT_SEED}" in text
    assert f"SIM_VERSION {simulate.SIM_VERSION}" in text


# --------------------------------------------------------------------------- errors


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda: simulate.simulate_subset("attack3", 100), "unknown subset kind 'attack3'"),
        (lambda: simulate.simulate_subset("normal", 1), "at least 2"),
        (lambda: simulate.simulate_subset("normal", 10.5), "at least 2"),
        (lambda: simulate.simulate_subset("normal", 100, seed=-1), "non-negative integer"),
        (lambda: simulate.simulate_subset("normal", 100, config="x"), "must be a SimConfig"),
        (lambda: simulate.simulate_dataset(rows={"attack9": 5}), "unknown subset kind"),
        (lambda: simulate.ClockConfig(gap=(5.0, 1.0)), r"gap must be a range"),
        (lambda: simulate.CameraConfig(depth_min=3.0), "depth_min must be below depth_max"),
        (lambda: simulate.CameraConfig(camera_drop=1.5), r"camera_drop must lie in \[0, 1\)"),
        (
            lambda: simulate.SimConfig(normal_mix=(("flying", 1.0),)),
            "normal_mix must pair scenarios",
        ),
        (lambda: simulate.DriveConfig(motor_gain=0.0), "motor_gain must be positive"),
        (lambda: simulate.DriveConfig(throttle_range=(0.1, 0.8)), "throttle_range must be"),
        (lambda: simulate.ClockConfig(dt_choices=(0.001,)), "same, non-zero length"),
        (lambda: simulate.SimConfig(drive=simulate.CameraConfig()), "drive must be a DriveConfig"),
        (lambda: simulate.SteeringConfig(steer_period=0.0), "steer_period must be positive"),
        (lambda: simulate.SceneConfig(dwell=(4.0, 0.5)), "dwell must be a range"),
        (lambda: simulate.LaserConfig(spurious_share=1.5), r"spurious_share must lie in \[0, 1\]"),
        (lambda: simulate.LaserConfig(clear_median=0.0), "clear_median must be positive"),
        (lambda: simulate.LaserConfig(spell_share=0.0), r"spell_share must lie in \(0, 1\)"),
        (lambda: simulate.LaserConfig(spell_median=0.0), "spell_median must be positive"),
        (lambda: simulate.ParkedConfig(steer_skip=1.0), r"steer_skip must lie in \[0, 1\)"),
        (lambda: simulate.ParkedConfig(background=0.0), "background must be positive"),
        (lambda: simulate.ParkedConfig(dt_choices=(0.001,)), "must have the same length"),
        (lambda: simulate.LaserConfig(rest_hold=1.5), r"rest_hold must lie in \[0, 1\]"),
        (lambda: simulate.LaserConfig(start_blinded=-0.1), r"start_blinded must lie in \[0, 1\]"),
        (lambda: simulate.DriveConfig(brake_deadband=0.9), "brake_deadband must lie in"),
        (lambda: simulate.DriveConfig(attack_speeds=()), "attack_speeds must be positive"),
        (lambda: simulate.DriveConfig(rebound_share=2.0), r"rebound_share must lie in \[0, 1\]"),
    ],
)
def test_bad_arguments_raise(call, message):
    with pytest.raises(AVPDataError, match=message):
        call()


def test_unwritable_folder_raises(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(AVPDataError, match="cannot create output folder"):
        simulate.write_dataset(
            blocker / "sub", rows={"normal": 100, "attack1": 100, "attack2": 100}
        )


def test_config_is_frozen():
    cfg = simulate.SimConfig()
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.drive.kp = 1.0  # type: ignore[misc]


# --------------------------------------------------------------------------- separability

FEATURES = ["armed", "v_des", "v_x", "v_y", "v", "d_obs", "delta", "psi", "r", "throttle"]


@pytest.mark.slow
def test_default_data_is_not_trivially_separable():
    """RF and naive Bayes on the paper's columns, row-shuffled folds (DATA.md).

    Under the default normal mix (the paper's list: every normal run drives)
    ``ArmDisarm`` 0 marks the parked attack subset, so row-shuffled CV is
    nearly perfect for a forest; it must still miss some rows, and naive
    Bayes must stay well below it.
    """
    from sklearn.ensemble import RandomForestClassifier
    from sklearn.model_selection import StratifiedKFold, cross_val_score
    from sklearn.naive_bayes import GaussianNB

    frames = simulate.simulate_dataset(seed=simulate.DEFAULT_SEED)
    data = pd.concat(frames.values(), ignore_index=True)
    X = data[FEATURES].fillna({"d_obs": 0.0}).to_numpy()
    y = data["label"].to_numpy()
    cv = StratifiedKFold(5, shuffle=True, random_state=0)
    nb = cross_val_score(GaussianNB(), X, y, cv=cv, scoring="f1").mean()
    # 2 folds of the 5 and 30 trees keep the test short; the data card reports the full
    # 5-fold figure. The forest is as good with 30 trees as with 100 (F1 on the first three
    # folds 0.9898 against 0.9901, 0.9872 with 10), and its folds agree (30 trees, the five
    # folds: 0.9883-0.9912; measured 2026-12-22), so both bounds keep their margins on two
    # (0.009 below 0.999, 0.09 above 0.9).
    rf = RandomForestClassifier(n_estimators=30, random_state=0, n_jobs=2)
    folds = list(cv.split(X, y))[:2]
    rf_scores = cross_val_score(rf, X, y, cv=folds, scoring="f1")
    assert 0.9 <= rf_scores.mean() < 0.999
    assert 0.5 <= nb < rf_scores.mean() - 0.1


def test_run_starts_cover_the_track_in_blocks():
    # Stratified starts: every block of six runs starts once in each sixth of the
    # loop, so a file of a few runs samples the whole track (DATA.md); seeded.
    a = simulate._stratified(np.random.default_rng(5))
    places = [next(a) for _ in range(60)]
    for block in range(10):
        sixths = sorted(int(6 * p) for p in places[6 * block : 6 * block + 6])
        assert sixths == [0, 1, 2, 3, 4, 5]
    b = simulate._stratified(np.random.default_rng(5))
    assert [next(b) for _ in range(60)] == places
