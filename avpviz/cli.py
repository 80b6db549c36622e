"""The ``avpviz`` command line.

Every subcommand is a thin shell over a library function. Bad input exits
with status 2 and one line on stderr naming the file and the problem; no
command prints a traceback (set ``AVPVIZ_DEBUG=1`` to see one).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Sequence
from pathlib import Path

from avpviz._utils import json_clean
from avpviz.errors import AVPDataError


def _json_default(obj):
    if hasattr(obj, "tolist"):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def _print_json(obj) -> None:
    print(json.dumps(json_clean(obj), indent=2, default=_json_default))


# --------------------------------------------------------------------------- commands


def _cmd_audit(args) -> int:
    from avpviz import dataset

    reports = []
    for path in args.files:
        reports.append(dataset.audit(dataset.read_log(path)))
    if args.json:
        _print_json(reports if len(reports) > 1 else reports[0])
    else:
        print("\n\n".join(dataset.format_audit(r) for r in reports))
    return 0


def _cmd_model(args) -> int:
    from avpviz import vehicle

    report = vehicle.model_report(vehicle.QCAR_PAPER, convention=args.convention, v_x=args.vx)
    if args.json:
        _print_json(report)
    else:
        print(vehicle.format_model_report(report))
    return 0


def _cmd_simulate(args) -> int:
    from avpviz import simulate

    rows = dict(simulate.DEFAULT_ROWS)
    for kind, value in (
        ("normal", args.normal_rows),
        ("attack1", args.attack1_rows),
        ("attack2", args.attack2_rows),
    ):
        if value is not None:
            if value < 2:
                raise AVPDataError(f"--{kind}-rows must be at least 2, not {value}", "simulate")
            rows[kind] = value
    config = simulate.SimConfig(normal_mix=simulate.NORMAL_MIXES[args.normal_mix])
    paths = simulate.write_dataset(
        args.out, seed=args.seed, rows=rows, compress=not args.no_compress, config=config
    )
    for kind, path in paths.items():
        print(f"{kind:8} {rows[kind]:>7,} rows  {path}")
    return 0


def _cmd_compare(args) -> int:
    from avpviz import realism

    rows = realism.compare_files(
        args.sim, args.real, two_sample=not args.no_two_sample, spread=args.spread
    )
    verdict = realism.verdict(rows)
    if args.json:
        _print_json(
            {
                "passed": verdict["passed"],
                "auc": verdict["auc"],
                "halves_auc": verdict["halves_auc"],
                "verdict": verdict,
                "metrics": rows,
            }
        )
    else:
        print(realism.format_comparison(rows))
    return 0 if verdict["passed"] else 1


def _fit_params(args):
    import dataclasses

    from avpviz import vehicle

    presets = {"physical": vehicle.QCAR_PHYSICAL, "paper": vehicle.QCAR_PAPER}
    params = presets[args.preset]
    given = {k: getattr(args, k) for k in ("m", "Iz", "lf", "lr") if getattr(args, k) is not None}
    if args.preset == "paper":  # the fit's start: the paper's 1 N/rad is far off
        given.setdefault("Cf", vehicle.QCAR_PHYSICAL.Cf)
        given.setdefault("Cr", vehicle.QCAR_PHYSICAL.Cr)
    return dataclasses.replace(params, **given)


def _cmd_fit(args) -> int:
    from avpviz import fit, sensed

    tables = [sensed.read_table(path) for path in args.logs]
    if args.map:
        maps = [sensed.parse_map(m) for m in args.map]
    else:
        maps = sensed.guess_maps([(t.attrs["name"], list(t.columns)) for t in tables])
    log = sensed.join(tables, maps, rate=args.rate)
    res = fit.fit_sensed(
        log,
        _fit_params(args),
        train=args.train,
        window=args.window,
        max_delay=args.max_delay,
        steering_gain=args.steering_gain,
        correct=not args.strict,
    )
    if args.json:
        _print_json({"mapping": [m.describe() for m in maps], **res.to_dict()})
    else:
        if not args.map:
            print("mapping guessed from the headers: " + "; ".join(m.describe() for m in maps))
        print(fit.format_fit(res))
    return 0


def _cmd_fetch(args) -> int:
    from avpviz import fetch

    paths = fetch.fetch_real(directory=args.dir, progress=not args.quiet)
    for name, path in paths.items():
        print(f"{name}  {path}")
    return 0


def _cmd_reproduce(args) -> int:
    from avpviz import reproduce

    return reproduce.main(args)


def _cmd_lesson(args) -> int:
    from avpviz import evaluate
    from avpviz.reproduce import _split_list
    from avpviz.ui import lesson

    page = lesson.build(
        data_dir=args.data,
        models=_split_list(args.models, _model_keys(), "model", "--models"),
        cv=_split_list(args.cv, evaluate.CV_SCHEMES, "cv scheme", "--cv"),
        features=args.features,
        seed=args.seed,
        threshold=args.threshold,
    )
    try:
        args.out.write_text(page, encoding="utf-8")
    except OSError as exc:
        raise AVPDataError(f"cannot write: {exc.strerror}", str(args.out)) from None
    print(f"{args.out}  {len(page.encode()) / 2**20:.1f} MiB, no server needed")
    return 0


def _model_keys() -> list[str]:
    from avpviz.catalog import MODELS

    return list(MODELS)


def _cmd_app(args) -> int:
    from avpviz.server import launch

    return launch.main(args)


# --------------------------------------------------------------------------- parser


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="avpviz",
        description="Anomaly Behavior Analysis of AV perception attacks (AVP-Dataset).",
    )
    from avpviz import __version__

    parser.add_argument("--version", action="version", version=f"avpviz {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("audit", help="report what is in AVP log files")
    p.add_argument("files", nargs="+", metavar="FILE", help="CSV files (plain or .gz)")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=_cmd_audit)

    p = sub.add_parser("model", help="print the QCar lateral state-space model")
    p.add_argument("--convention", choices=("paper", "textbook"), default="paper")
    p.add_argument("--vx", type=float, default=None, help="longitudinal speed [m/s] (default 1)")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=_cmd_model)

    p = sub.add_parser("simulate", help="write simulated QCar logs in the AVP format")
    p.add_argument("--out", required=True, type=Path, help="output folder")
    p.add_argument("--seed", type=int, default=None, help="random seed (default: the bundled one)")
    p.add_argument("--normal-rows", type=int, default=None)
    p.add_argument("--attack1-rows", type=int, default=None)
    p.add_argument("--attack2-rows", type=int, default=None)
    p.add_argument("--no-compress", action="store_true", help="write plain .csv, not .csv.gz")
    p.add_argument(
        "--normal-mix",
        choices=("paper", "with-parked"),
        default="paper",
        help="scenario mix of the normal subset, an assumption: the paper's list (driving, "
        "obstacle braking, following; default) or that plus a parked, disarmed car",
    )
    p.set_defaults(func=_cmd_simulate)

    _add_compare_parser(sub)
    _add_fit_parser(sub)

    p = sub.add_parser("fetch", help="download the real AVP-Dataset files")
    p.add_argument("--dir", type=Path, default=None, help="target folder (default: user cache)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_fetch)

    p = sub.add_parser("reproduce", help="run the paper's evaluation protocol")
    _add_reproduce_args(p)
    p.set_defaults(func=_cmd_reproduce)

    _add_lesson_parser(sub)

    _add_app_parser(sub)
    return parser


def _add_compare_parser(sub) -> None:
    """``avpviz compare SIM REAL``: the realism verdict."""
    p = sub.add_parser(
        "compare",
        help="compare a simulated log with a real one (exit 0 realistic, 1 not, 2 bad input)",
        description="Realistic: every metric within its tolerance (with --spread: within the "
        "tolerance or the real runs' spread) and the two-sample AUC of SIM against REAL at most "
        "that of REAL's first half against its second half.",
    )
    p.add_argument("sim", type=Path, metavar="SIM")
    p.add_argument("real", type=Path, metavar="REAL")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.add_argument(
        "--no-two-sample",
        action="store_true",
        help="skip the classifier two-sample tests (SIM vs REAL and REAL's halves, ~9 s of CPU "
        "for 16k rows); the verdict then covers the metrics only",
    )
    p.add_argument(
        "--spread",
        action="store_true",
        help="also give each metric how far files resampled from REAL's own runs move it "
        "(200 resamples, ~7 s for 16k rows) and judge each metric on the tolerance or that "
        "spread; a REAL of one continuous run keeps the fixed tolerances (and says so)",
    )
    p.set_defaults(func=_cmd_compare)


def _add_lesson_parser(sub) -> None:
    """``avpviz lesson``: the threshold lesson as one HTML file."""
    p = sub.add_parser("lesson", help="write the threshold lesson as one HTML file (no server)")
    _add_data_source(p)
    p.add_argument("--models", default="lr,rf,xgb,knn,svc,mlp,nb", help="comma-separated keys")
    p.add_argument("--cv", default="stratified", help="comma list of stratified, runs, blocked")
    p.add_argument("--features", default="paper", help="paper, physics or all")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threshold", type=float, default=0.5, help="the slider's first T")
    p.add_argument("--out", required=True, type=Path, help="the HTML file to write")
    p.set_defaults(func=_cmd_lesson)


def _add_app_parser(sub) -> None:
    """``avpviz app``: serve the app with Voila."""
    p = sub.add_parser("app", help="serve the app with Voila")
    p.add_argument(
        "--host",
        default="127.0.0.1",
        help="address to listen on (default 127.0.0.1: this machine; 0.0.0.0: a class network)",
    )
    p.add_argument("--port", type=int, default=8866)
    p.add_argument("--no-browser", action="store_true", help="do not open a browser")
    p.add_argument(
        "--pool",
        type=int,
        default=None,
        metavar="N",
        help="preheated kernels kept ready (default 1, 0 below 2 GiB; about 320 MB each)",
    )
    p.add_argument(
        "--no-preheat",
        action="store_true",
        help="same as --pool 0 (saves about 320 MB; each page load then waits ~6 s more)",
    )
    p.add_argument(
        "--no-fork",
        action="store_true",
        help="start each kernel as a new Python process (Linux default: kernels are forked "
        "from a template that imported the libraries and read the data once)",
    )
    p.add_argument(
        "--max-kernels",
        type=int,
        default=None,
        metavar="M",
        help="most kernels at once, pool included; more page requests get a 'server full' "
        "page (default: one per 512 MiB of memory beyond 512 MiB, at most 40)",
    )
    p.add_argument(
        "--allow-host",
        action="append",
        metavar="NAME",
        help="accept this host name in requests (repeatable; IP addresses, localhost and "
        "this machine's names are always accepted)",
    )
    p.add_argument(
        "--token-file",
        default=None,
        metavar="FILE",
        help="file whose first line is the shared token students open once as ?token=... "
        "(default $AVPVIZ_TOKEN; none); the token is printed once, here",
    )
    # Refused with a message: a token on the command line is in every user's `ps`.
    p.add_argument("--token", default=None, help=argparse.SUPPRESS)
    p.set_defaults(func=_cmd_app)


def _add_fit_parser(sub) -> None:
    p = sub.add_parser(
        "fit",
        help="fit the behaviour model (delay, tyre stiffnesses) to a car's own sensed log",
        description="Join one or more CSV files of a sensed log on their timestamps, fit the "
        "command delay and the tyre stiffnesses on the first part and judge the models on the "
        "rest. Roles: time, speed, steering, yaw_rate, lateral_speed (optional); units: s, ms, "
        "us, ns; m/s, km/h; rad, deg; rad/s, deg/s. A leading - flips a column's sign; "
        "time=SEC+NSEC reads a ROS stamp.",
    )
    p.add_argument("logs", nargs="+", metavar="LOG", help="CSV files (plain or .gz)")
    p.add_argument(
        "--map",
        action="append",
        metavar="ROLE=COLUMN[:UNIT]",
        help="which column plays which role (repeatable; time may be given once per file); "
        "default: guessed from the headers",
    )
    p.add_argument(
        "--preset",
        choices=("physical", "paper"),
        default="physical",
        help="mass, inertia and lengths: the QCar of the paper's Table II (both presets share "
        "them; the fit starts from 65 N/rad)",
    )
    for name, unit in (("m", "kg"), ("Iz", "kg m^2"), ("lf", "m"), ("lr", "m")):
        p.add_argument(f"--{name}", type=float, default=None, help=f"override [{unit}]")
    p.add_argument("--rate", type=float, default=100.0, help="grid rate [Hz] (default 100)")
    p.add_argument("--train", type=float, default=0.7, help="share fitted on (default 0.7)")
    p.add_argument("--window", type=float, default=4.0, help="free-run window [s] (default 4)")
    p.add_argument("--max-delay", type=float, default=0.5, help="largest delay tried [s]")
    p.add_argument("--steering-gain", action="store_true", help="also fit a steering gain")
    p.add_argument(
        "--strict",
        action="store_true",
        help="refuse a yaw rate that looks like deg/s or sign-flipped (default: correct it "
        "and say so)",
    )
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=_cmd_fit)


def _add_data_source(p: argparse.ArgumentParser) -> None:
    """``--data DIR | --simulated``: which data a command evaluates."""
    src = p.add_mutually_exclusive_group()
    src.add_argument("--data", type=Path, help="folder with the three real AVP files")
    src.add_argument("--simulated", action="store_true", help="the bundled simulated dataset")


def _add_reproduce_args(p: argparse.ArgumentParser) -> None:
    _add_data_source(p)
    p.add_argument(
        "--models",
        default="lr,rf,xgb,knn,svc,mlp,nb,rule,flagall,iforest,ocsvm,physres",
        help="comma-separated keys: the seven classifiers, the rules beside them (rule: the best "
        "single-column rule per fold; flagall: flag everything), the normal-only detectors",
    )
    p.add_argument("--features", default="paper", help="paper, physics or all (classifiers)")
    p.add_argument(
        "--moving-only",
        action="store_true",
        help="the normal subsets and the moving-car attack subsets only (the parked car left "
        "out): the laser attack that matters, measured on its own",
    )
    p.add_argument(
        "--drop-columns",
        default="",
        help="comma list of paper columns to leave out of the classifiers' features (ArmDisarm, "
        "LongitudinalSpeed, ... or canonical names), or standing-car: ArmDisarm, the speeds, "
        "throttle and yaw angle, what gives a standing car away",
    )
    p.add_argument(
        "--detector-features",
        default=None,
        help="features of the normal-only detectors (default physics: they score distance "
        "from normal behaviour, which the model residuals measure)",
    )
    p.add_argument(
        "--cv",
        default="stratified,runs,recordings,blocked",
        help="comma list of stratified (the paper's), runs (whole runs held out; a one-run "
        "subset is cut into chunks), recordings (whole recordings held out, never cut), "
        "blocked (time blocks per class); only these run",
    )
    rep = p.add_mutually_exclusive_group()
    rep.add_argument(
        "--report",
        action="store_true",
        help="also build the report (every scheme x paper/physics features, findings); "
        "default: only when every scheme is asked for",
    )
    rep.add_argument("--no-report", action="store_true", help="never build the report")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", type=Path, default=None, metavar="OUT", help="write JSON")
    p.add_argument("--scores", type=Path, default=None, metavar="OUT.csv", help="write scores")
    p.add_argument("--no-cache", action="store_true", help="recompute, do not use the cache")


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except AVPDataError as exc:
        print(f"avpviz {args.command}: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"avpviz {args.command}: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # never a traceback for users
        if os.environ.get("AVPVIZ_DEBUG"):
            raise
        msg = " ".join(str(exc).split()) or type(exc).__name__
        print(f"avpviz {args.command}: internal error: {msg}", file=sys.stderr)
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
