"""Benchmark: fitting a 10-minute sensed log at 100 Hz (target: within 10 s on 2 cores).

The log is simulated (:func:`avpviz.sensed.simulate_sensed`: textbook model,
Cf 40 / Cr 60 N/rad, 0.12 s delay, commands at ~33 Hz and a gyroscope at
~30 Hz in two files, deg/s and a flipped sign), joined onto a 100 Hz grid
(60,000 rows) and fitted (:func:`avpviz.fit.fit_sensed`, default settings).
Times: the join and the fit (check, least squares, held-out judging), wall and
CPU seconds, best of ``--repeat``, with the load average (the machine may be
shared) and the fitted figures against the truth.

Usage::

    python benchmarks/bench_fit.py [--repeat 3] [--out results.json]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import time

from avpviz import fit, sensed, vehicle

TRUTH = dataclasses.replace(vehicle.QCAR_PHYSICAL, Cf=40.0, Cr=60.0)
MAPS = ["time=stamp", "speed=speed", "steering=steering", "yaw_rate=gz"]


def _timed(fn):
    w, c = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - w, time.process_time() - c


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    files = sensed.simulate_sensed(
        TRUTH, duration=60 * args.minutes, seed=0, yaw_unit="deg/s", yaw_sign=-1
    )
    tables = []
    for name, frame in files.items():
        frame.attrs["name"] = name
        tables.append(frame)
    maps = [sensed.parse_map(m) for m in MAPS]
    load0 = os.getloadavg()
    rows = []
    for _ in range(args.repeat):
        log, jw, jc = _timed(lambda: sensed.join(tables, maps, rate=100.0))
        res, fw, fc = _timed(lambda log=log: fit.fit_sensed(log))
        rows.append({"join_wall": jw, "join_cpu": jc, "fit_wall": fw, "fit_cpu": fc})
    best = {k: min(r[k] for r in rows) for k in rows[0]}
    report = {
        "rows": len(log.frame),
        "minutes": args.minutes,
        "best": best,
        "load_before": load0,
        "load_after": os.getloadavg(),
        "cpus": os.cpu_count(),
        "fitted": {
            "delay": res.delay,
            "Cf": res.params.Cf,
            "Cr": res.params.Cr,
            "nfev": res.nfev,
            "problems": res.problems,
        },
        "truth": {"delay": 0.12, "Cf": TRUTH.Cf, "Cr": TRUTH.Cr},
    }
    print(
        f"{report['rows']:,} rows ({args.minutes:g} min at 100 Hz): join {best['join_wall']:.2f} s "
        f"wall, fit {best['fit_wall']:.2f} s wall / {best['fit_cpu']:.2f} s CPU "
        f"(best of {args.repeat}; load {load0[0]:.1f} -> {report['load_after'][0]:.1f} on "
        f"{report['cpus']} CPUs)"
    )
    print(
        f"fitted delay {res.delay:.4f} s (truth 0.12), Cf {res.params.Cf:.1f} (40), "
        f"Cr {res.params.Cr:.1f} (60) N/rad, {res.nfev} evaluations"
    )
    if args.out:
        with open(args.out, "w") as fh:
            json.dump(report, fh, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
