"""`s2l bench --json OUT`: the performance suite (keys `<component>.<metric>_ms.{p50,p90,p99}`)."""

from __future__ import annotations


def register(sub) -> None:
    p = sub.add_parser("bench", help="run the performance suite and write JSON")
    p.add_argument("--json", required=True, metavar="OUT", help="output JSON file")
    p.add_argument("--only", nargs="*", metavar="COMPONENT", help="run only these components")
    p.add_argument("--quick", action="store_true", help="fewer repetitions (for smoke tests)")
    p.set_defaults(func=run)


def run(args) -> int:
    import json

    from s2l_slam.bench import run_benchmarks, write_report

    report = run_benchmarks(args.only, quick=args.quick)
    write_report(report, args.json)
    print(json.dumps(report, indent=2, sort_keys=True))
    return 0
