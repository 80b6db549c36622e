"""Loader, dataset and audit: valid variants read alike, bad input gets one clear line."""

from __future__ import annotations

import gzip
import json

import numpy as np
import pytest
from conftest import synthetic_log, to_real_csv

from avpviz import cli, dataset, schema
from avpviz.errors import AVPDataError


@pytest.fixture
def log():
    return synthetic_log(900, seed=1, gaps=(300, 600))


@pytest.fixture
def real_csv(tmp_path, log):
    path = tmp_path / "attack.csv"
    to_real_csv(log, path)
    return path


# --------------------------------------------------------------------------- valid variants


def _variant(kind, log, tmp_path):
    path = tmp_path / f"{kind}.csv"
    if kind == "real":
        to_real_csv(log, path)
    elif kind == "paper_names":
        names = {c.name: c.paper_name for c in schema.COLUMNS if c.paper_name}
        log.drop(columns=["v_cmd", "delta_cmd"]).rename(columns=names).to_csv(path, index=False)
    elif kind == "canonical":
        log.to_csv(path, index=False)
    elif kind == "shuffled":
        cols = list(log.columns)
        np.random.default_rng(0).shuffle(cols)
        to_real_csv(log[cols], path)
    elif kind == "bom":
        to_real_csv(log, path)
        path.write_bytes(b"\xef\xbb\xbf" + path.read_bytes())
    elif kind == "gzip":
        plain = tmp_path / "plain.csv"
        to_real_csv(log, plain)
        path = tmp_path / "attack.csv.gz"
        path.write_bytes(gzip.compress(plain.read_bytes()))
    elif kind == "lf":
        to_real_csv(log, path, newline="\n")
    elif kind == "extra":
        log.assign(note=np.arange(len(log)) % 3).pipe(to_real_csv, path)
    elif kind == "empty_distance":
        frame = log.copy()
        to_real_csv(frame, path)
        text = path.read_text().splitlines()
        # blank the obstacle distance on two rows and write 'nan' on one, as the real files do
        col = text[0].split(",").index("ObstacleDistance (m)")
        for i, cell in ((5, ""), (6, ""), (7, "nan")):
            parts = text[i].split(",")
            parts[col] = cell
            text[i] = ",".join(parts)
        path.write_text("\r\n".join(text) + "\r\n")
    return path


VARIANTS = [
    "real",
    "paper_names",
    "canonical",
    "shuffled",
    "bom",
    "gzip",
    "lf",
    "extra",
    "empty_distance",
]


@pytest.mark.parametrize("kind", VARIANTS)
def test_valid_variants_read_to_the_same_canonical_frame(kind, log, tmp_path):
    frame = dataset.read_log(_variant(kind, log, tmp_path))
    assert len(frame) == len(log)
    assert set(schema.REQUIRED) <= set(frame.columns)
    np.testing.assert_allclose(frame["t"], log["t"], rtol=1e-12)
    np.testing.assert_allclose(frame["v_x"], log["v_x"], rtol=1e-12)
    assert frame["run"].nunique() == 3  # two 10 s gaps
    if kind == "extra":
        assert frame.attrs["extra_columns"] == ["note"]
        assert "note" in frame
    if kind == "empty_distance":
        assert frame["d_obs"].isna().sum() == 3


def test_runs_split_at_gaps_far_above_median():
    t = np.concatenate([np.arange(100) * 0.0017, 20 + np.arange(50) * 0.0017])
    runs = dataset.segment_runs(t)
    assert runs.tolist() == [0] * 100 + [1] * 50
    # ordinary jitter (1.0 to 2.0 ms) never splits
    jitter = np.cumsum(np.random.default_rng(0).choice([0.001, 0.0016, 0.0017, 0.002], 1000))
    assert dataset.segment_runs(jitter).max() == 0


def test_real_file_audit(real_attack_file):
    report = dataset.audit(dataset.read_log(real_attack_file))
    assert report["rows"] == 16_119
    assert report["runs"] == 5
    assert 550 < report["median_rate_hz"] < 650
    assert report["labels"] == {"1": 16_119}
    d = report["derived"]
    assert d["vy_formula_share"] > 0.999
    assert d["psi_formula_share"] > 0.999
    assert d["r_diff_share"] > 0.99
    assert d["r_diff_k"] == pytest.approx(602.41, abs=0.05)
    assert d["computed"]


def test_audit_counts_empty_and_zero(log, tmp_path):
    frame = dataset.read_log(_variant("empty_distance", log, tmp_path))
    report = dataset.audit(frame)
    assert report["empty"]["d_obs"] == 3
    assert report["zero"]["d_obs"] == int((frame["d_obs"] == 0).sum())
    assert report["derived"]["computed"]  # the synthetic log computes them like the real files
    json.dumps(report)  # serialisable


def test_audit_sees_sensed_states(log, tmp_path):
    noisy = log.assign(v_y=log["v_y"] + 0.01 * np.random.default_rng(2).standard_normal(len(log)))
    path = tmp_path / "noisy.csv"
    to_real_csv(noisy, path)
    d = dataset.audit(dataset.read_log(path))["derived"]
    assert d["vy_formula_share"] < 0.5
    assert not d["computed"]


# --------------------------------------------------------------------------- bad input


def _write(tmp_path, name, content: bytes | str):
    path = tmp_path / name
    if isinstance(content, str):
        content = content.encode()
    path.write_bytes(content)
    return path


HEADER = ",".join(schema.REAL_HEADER)
ROW = "35.32,1,1.74,0.017,0,0.017,1.64,-0.029,1.75,-0.029,0,0,0.69,1"


def _bad_cases():
    good = HEADER + "\r\n" + ROW + "\r\n"
    return [
        ("empty", b"", r"empty\.csv: file is empty"),
        ("blank", b"\r\n  \r\n", r"file is empty"),
        ("header_only", HEADER + "\r\n", r"header but no data rows"),
        (
            "missing_cols",
            "Timestamp (s),LongitudinalSpeed (m/s)\n1,2\n",
            r"missing required columns: armed \(ArmDisarm\), v_des .*throttle \(Throttle \(%\)\)",
        ),
        (
            "non_numeric",
            good + ROW.replace("0.017,0,", "0.017,abc,", 1) + "\r\n",
            r"column 'LateralSpeed \(m/s\)' has a non-numeric value 'abc' on line 3",
        ),
        (
            "non_finite",
            good + ROW.replace("0.69", "inf") + "\r\n",
            r"column 'Throttle \(%\)' has a non-finite value 'inf' on line 3",
        ),
        (
            "backwards",
            good + ROW.replace("35.32", "35.00") + "\r\n",
            r"timestamps go backwards on line 3 \(35 s after 35.32 s\)",
        ),
        ("not_utf8", (HEADER + "\r\n" + ROW + ",\xe9\r\n").encode("latin-1"), r"not UTF-8 text"),
        ("binary", b"\x00\x01\x02\x03" * 100, r"binary file, not a CSV"),
        ("html", "<!DOCTYPE html><html><body>404</body></html>", r"looks like an HTML/XML page"),
        ("xlsx", b"PK\x03\x04" + b"\x00" * 100, r"spreadsheet \(\.xlsx/\.ods\): export it as CSV"),
        ("xls", b"\xd0\xcf\x11\xe0" + b"\x00" * 100, r"old Excel spreadsheet"),
        ("json", '{"a": 1}', r"looks like JSON"),
        ("one_column", "hello\nworld\n", r"no comma-separated header"),
        (
            "ragged",
            good + ROW + ",7\r\n",
            r"line 3 has 15 fields, the header has 14",
        ),
        ("short_row", good + "35.4,1,2\r\n", r"line 3 has 3 fields, the header has 14"),
        (
            "empty_time",
            good + ROW.replace("35.32", "") + "\r\n",
            r"column 'Timestamp \(s\)' has an empty value on line 3",
        ),
        (
            "bad_flag",
            good + ROW.replace("35.32,1,", "35.33,7,") + "\r\n",
            r"column 'ArmDisarm' must be 0 or 1, found 7 on line 3",
        ),
        (
            "duplicate",
            HEADER + ",Longitudinal Speed\r\n" + ROW + ",1\r\n",
            r"columns 'LongitudinalSpeed \(m/s\)' and 'Longitudinal Speed' both mean 'v_x'",
        ),
        ("bad_gzip", b"\x1f\x8b\x08\x00garbage", r"damaged gzip file"),
    ]


@pytest.mark.parametrize("case, content, message", _bad_cases(), ids=[c[0] for c in _bad_cases()])
def test_bad_input_one_line_naming_the_file(case, content, message, tmp_path):
    path = _write(tmp_path, f"{case}.csv", content)
    with pytest.raises(AVPDataError, match=message) as info:
        dataset.read_log(path)
    text = str(info.value)
    assert "\n" not in text
    assert text.startswith(f"{case}.csv: ")


def test_size_limit(tmp_path, real_csv):
    with pytest.raises(AVPDataError, match=r"attack\.csv: file is .* above the 0 MiB limit"):
        dataset.read_log(real_csv, max_bytes=1000)
    gz = _write(tmp_path, "big.csv.gz", gzip.compress(real_csv.read_bytes()))
    assert gz.stat().st_size < real_csv.stat().st_size
    with pytest.raises(AVPDataError, match=r"big\.csv\.gz: decompresses to more than"):
        dataset.read_log(gz, max_bytes=gz.stat().st_size + 10)


def test_missing_file(tmp_path):
    with pytest.raises(AVPDataError, match=r"nope\.csv: file not found"):
        dataset.read_log(tmp_path / "nope.csv")


def test_reads_bytes_and_file_objects(real_csv):
    from_bytes = dataset.read_log(real_csv.read_bytes(), name="upload.csv")
    assert from_bytes.attrs["source"] == "upload.csv"
    with real_csv.open("rb") as fh:
        from_fh = dataset.read_log(fh)
    assert from_fh.equals(from_bytes)


# --------------------------------------------------------------------------- dataset


def test_labels_from_datatype_or_assigned(tmp_path, log):
    attack = tmp_path / "a.csv"
    to_real_csv(log, attack)
    unlabeled = tmp_path / "n.csv"
    to_real_csv(log.drop(columns="label"), unlabeled)
    ds = dataset.Dataset().load(attack).load(unlabeled, label="normal")
    assert [s.label for s in ds] == [1, 0]
    with pytest.raises(AVPDataError, match=r"n\.csv: has no DataType column: say whether"):
        dataset.Dataset().load(unlabeled)
    with pytest.raises(
        AVPDataError, match=r"DataType in the file is 1 but the subset was assigned normal"
    ):
        dataset.Dataset().load(attack, label="normal")
    with pytest.raises(AVPDataError, match=r"label must be 'normal' or 'attack', not 'bad'"):
        dataset.Dataset().load(attack, label="bad")


def test_bad_file_leaves_loaded_dataset_unchanged(tmp_path, real_csv):
    ds = dataset.Dataset().load(real_csv)
    before = ds.frame()
    bad = _write(tmp_path, "bad.csv", HEADER + "\r\n" + ROW + ",extra\r\n")
    with pytest.raises(AVPDataError):
        ds = ds.load(bad)
    assert ds.names == ["attack.csv"]
    assert ds.frame().equals(before)


def test_frame_has_dataset_wide_runs_and_provenance(tmp_path, log):
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    to_real_csv(log, a)
    to_real_csv(log.assign(label=0), b)
    ds = dataset.Dataset().load(a).load(b)
    frame = ds.frame()
    assert len(frame) == 2 * len(log)
    assert frame["run"].nunique() == 6
    assert set(frame["subset"]) == {"a.csv", "b.csv"}
    prov = ds["a.csv"].provenance
    assert prov["sha256"] == __import__("hashlib").sha256(a.read_bytes()).hexdigest()
    assert prov["origin"] == "real"
    ds.check_trainable()
    with pytest.raises(
        AVPDataError, match="training needs normal and attack data; loaded: only attack"
    ):
        ds.remove("b.csv").check_trainable()
    assert ds.fingerprint() != ds.remove("b.csv").fingerprint()


# --------------------------------------------------------------------------- CLI


def test_cli_audit_text_and_json(real_csv, capsys):
    assert cli.main(["audit", str(real_csv)]) == 0
    out = capsys.readouterr().out
    assert "rows            900" in out and "3 run(s)" in out
    assert cli.main(["audit", "--json", str(real_csv)]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["rows"] == 900 and report["runs"] == 3


def test_cli_bad_input_exit_2_one_line(tmp_path, capsys):
    bad = _write(tmp_path, "page.csv", "<html>not found</html>")
    assert cli.main(["audit", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert "page.csv" in err and "Traceback" not in err


def test_audit_of_a_parked_log_does_not_call_its_states_computed():
    from conftest import synthetic_log

    from avpviz.dataset import audit, format_audit

    frame = synthetic_log(300, seed=4, label=1)
    for c in ("v_x", "v", "v_y", "psi", "r", "delta"):
        frame[c] = 0.0
    text = format_audit(audit(frame, "parked"))
    assert "COMPUTED" not in text
    assert "identities hold trivially" in text
    moving = format_audit(audit(synthetic_log(300, seed=4, label=1), "moving"))
    assert "COMPUTED from speed and steering" in moving
