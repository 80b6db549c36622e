"""benchmarks/realism_seeds.py: the per-seed realism table and its config overrides."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

from avpviz import simulate

ROOT = Path(__file__).resolve().parents[1]
REAL_DIR = ROOT.parent / "shared" / "avp-real"


def _module():
    # Registered under its name: the script's worker processes unpickle its functions by it.
    if "realism_seeds" not in sys.modules:
        spec = importlib.util.spec_from_file_location(
            "realism_seeds", ROOT / "benchmarks" / "realism_seeds.py"
        )
        module = importlib.util.module_from_spec(spec)
        sys.modules["realism_seeds"] = module
        spec.loader.exec_module(module)
    return sys.modules["realism_seeds"]


def test_set_replaces_one_field_of_one_part():
    cfg = _module().config_with(["laser.spell_median=0.9", "drive.attack_speeds=(1.5, 1.75)"])
    assert cfg.laser.spell_median == 0.9
    assert cfg.drive.attack_speeds == (1.5, 1.75)
    default = simulate.SimConfig()
    assert cfg.laser.spell_sigma == default.laser.spell_sigma
    assert cfg.steering == default.steering


@pytest.mark.parametrize(
    ("setting", "message"),
    [
        ("laser.spell_median", "expected PART.FIELD=VALUE"),
        ("spell_median=0.9", "expected PART.FIELD=VALUE"),
        ("lasers.spell_median=0.9", "SimConfig has no part 'lasers'"),
        ("laser.spell_length=0.9", "LaserConfig has no field 'spell_length'"),
        ("laser.spell_median=abc", "is not a Python literal"),
        ("laser.spell_median=-1", "spell_median must be positive"),
    ],
)
def test_bad_setting_exits_2_with_one_line(setting, message, capsys, tmp_path):
    module = _module()
    assert module.main(["--set", setting, "--real", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0]


def test_without_the_real_files_it_says_so(capsys, tmp_path):
    assert _module().main(["--seeds", "0", "--real", str(tmp_path)]) == 0
    assert "real files not found" in capsys.readouterr().out


@pytest.mark.skipif(
    not (REAL_DIR / "AVP-Abnormal-Dataset-2.csv").is_file(), reason="real AVP files absent"
)
def test_summary_counts_the_seeds_that_miss_each_metric(capsys):
    # The parked scenario with its background moved far off the real one's 2.1 m
    # must miss the distance quantiles on both seeds, and the summary must say so.
    module = _module()
    args = ["--seeds", "0,1", "--kinds", "attack2", "--no-auc", "--real", str(REAL_DIR)]
    assert module.main([*args, "--set", "parked.background=1.3"]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    summary = out[-1]
    assert summary.startswith("attack2: every metric within tolerance on 0 of 2 seeds")
    assert "valid distance 50th percentile 2" in summary
    # and the verdict (here on the metrics only, the AUC skipped) fails both seeds
    assert out[-2] == "attack2: realistic on 0 of 2 seeds (rule: every metric within the tolerance)"
    assert all(line.endswith("| no |") for line in out[2:4])


def test_bad_bootstrap_exits_2_with_one_line(capsys, tmp_path):
    assert _module().main(["--bootstrap", "-1", "--real", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--bootstrap must be 0 or more" in err[0]


@pytest.mark.skipif(
    not (REAL_DIR / "AVP-Abnormal-Dataset-1.csv").is_file(), reason="real AVP files absent"
)
@pytest.mark.slow
def test_bootstrap_reports_the_real_runs_and_the_seeds_beyond_their_spread(capsys):
    # A moving car whose depth camera never sees past 1.3 m: the valid-distance
    # quantiles above the median leave both the tolerance and the real runs'
    # spread, and the line counting the seeds within either must say so.
    module = _module()
    args = ["--seeds", "0", "--kinds", "attack1,attack2", "--no-auc", "--real", str(REAL_DIR)]
    assert module.main([*args, "--bootstrap", "20", "--set", "scene.view=(0.96, 1.1)"]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    verdict = next(line for line in out if line.startswith("attack1: realistic on"))
    assert verdict == (
        "attack1: realistic on 0 of 1 seeds "
        "(rule: every metric within the tolerance or the real runs' 95 % spread)"
    )
    within = next(line for line in out if "real runs' 95 % spread on every metric" in line)
    assert within.startswith(
        "attack1: within the tolerance or the real runs' 95 % spread on every metric: 0 of 1 seeds"
    )
    assert "valid distance 95th percentile 1" in within
    boot = next(line for line in out if line.startswith("attack1: real runs resampled (20 files"))
    assert "every metric within tolerance on" in boot
    assert out[-1] == (
        "attack2: real runs resampled: resampling runs needs a log of at least 2 runs, got 1 "
        "(a continuous log has no run-to-run spread)"
    )
