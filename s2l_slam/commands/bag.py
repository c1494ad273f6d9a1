"""`s2l bag info|recover|play BAG`: look into, repair and replay rosbag2 MCAP bags."""

from __future__ import annotations


def register(sub) -> None:
    p = sub.add_parser("bag", help="inspect, recover or play a rosbag2 MCAP bag")
    verbs = p.add_subparsers(dest="verb", required=True, metavar="VERB")

    info = verbs.add_parser("info", help="topics, types, QoS and message counts")
    info.add_argument("bag")
    info.set_defaults(func=run_info)

    recover = verbs.add_parser(
        "recover", help="rebuild a bag whose recorder was killed or whose file is damaged (like ros2 bag reindex)"
    )
    recover.add_argument("bag")
    recover.set_defaults(func=run_recover)

    play = verbs.add_parser("play", help="publish a bag (the `player` node)")
    play.add_argument("bag")
    play.add_argument("--rate", type=float, default=1.0, help="speed factor on the recorded timing")
    play.add_argument("--fast", action="store_true", help="as fast as reliable subscribers acknowledge (a slow one may still lose messages: use --rate)")
    play.add_argument("--topics", nargs="*", default=[], help="publish only these topics")
    play.add_argument("--exclude", nargs="*", default=[], help="never publish these topics")
    play.add_argument("--exclude-transforms-from", nargs="*", default=[], metavar="FRAME",
                      help="drop /tf transforms from these parent frames, keeping the rest (map: the recorded "
                           "SLAM's map->odom, for a live SLAM fed the bag's sensors)")
    play.add_argument("--no-clock", action="store_true", help="do not publish the bag's time on /clock")
    play.add_argument("--static-first", action="store_true",
                      help="publish every /tf_static message before the rest (a tree recorded late)")
    play.set_defaults(func=run_play)


def run_info(args) -> int:
    import json
    from collections import Counter

    from s2l_slam.bag.io import BagContents, read_bag

    contents = BagContents(files=[])
    counts = Counter(m.topic for m in read_bag(args.bag, contents))
    report = {
        "files": [str(f) for f in contents.files],
        "messages": sum(counts.values()),
        "topics": {
            t: {
                "type": info.msgtype,
                "count": counts.get(t, 0),
                "durability": [q.durability.name.lower() for q in info.qos],
                "reliability": [q.reliability.name.lower() for q in info.qos],
            }
            for t, info in sorted(contents.topics.items())
        },
        "problems": contents.problems,
    }
    print(json.dumps(report, indent=2))
    return 1 if contents.problems else 0


def run_recover(args) -> int:
    from s2l_slam.bag.recover import recover_bag

    report = recover_bag(args.bag)
    for problem in report.problems:
        print(f"damage: {problem}")
    print(f"recovered {report.messages} messages on {len(report.per_topic)} topics into {report.bag}")
    for topic, n in sorted(report.per_topic.items()):
        print(f"  {topic}: {n}")
    if report.skipped_topics:
        print("skipped (type unknown here): " + ", ".join(report.skipped_topics))
    print(f"original kept as {report.original}")
    return 0


def run_play(args) -> int:
    from s2l_slam.nodes.base import run_node
    from s2l_slam.nodes.player_node import PlayerNode

    params = {
        "bag": args.bag,
        "rate": args.rate,
        "fast": args.fast,
        "topics": list(args.topics),
        "exclude": list(args.exclude),
        "exclude_transforms_from": list(args.exclude_transforms_from),
        "publish_clock": not args.no_clock,
        "static_first": args.static_first,
    }
    overrides = {k: v for k, v in params.items() if v != []}
    node = run_node(PlayerNode, [], until=lambda n: n.finished, parameter_overrides=overrides)
    return 1 if node.contents.problems else 0
