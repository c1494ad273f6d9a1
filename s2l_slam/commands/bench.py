"""`s2l bench --json OUT`: the performance suite (keys `<component>.<metric>_ms.{p50,p90,p99}`)."""

from __future__ import annotations


def register(sub) -> None:
    from s2l_slam.bench import BENCHMARKS, MODEL_BENCHMARKS
    from s2l_slam.commands import add_model_option

    p = sub.add_parser("bench", help="run the performance suite and write JSON")
    p.add_argument("--json", required=True, metavar="OUT", help="output JSON file")
    p.add_argument("--only", nargs="+", choices=list(BENCHMARKS), metavar="COMPONENT",
                   help=f"run only these components ({', '.join(BENCHMARKS)}; default all)")
    p.add_argument("--quick", action="store_true", help="fewer repetitions (for smoke tests)")
    add_model_option(p, default="the shipped model; used by " + " and ".join(MODEL_BENCHMARKS))
    p.set_defaults(func=run)


def run(args) -> int:
    from s2l_slam.bench import run_benchmarks, write_report
    from s2l_slam.net.weights import load_weights
    from s2l_slam.jsonio import to_json

    if args.model:
        load_weights(args.model)  # a missing or incompatible file is the error, before any benchmark runs
    report = run_benchmarks(args.only, quick=args.quick, model=args.model)
    write_report(report, args.json)
    print(to_json(report, indent=2, sort_keys=True))
    return 0
