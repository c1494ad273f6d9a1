"""The `s2l` command."""

from __future__ import annotations

import argparse
import contextlib
import importlib
import os
import sys

# Each module in s2l_slam.commands adds one subcommand (see s2l_slam/commands/__init__.py).
COMMAND_MODULES = [
    "bench",
    "slam_log",
    "slam_bag",
    "bag",
    "demo",
    "experiment",
    "replay",
    "train",
    "eval_net",
    "figure",
    "dataset",
    "world",
]


CLEAR_LINE = "\r\033[K"
ROS_CONSOLE_FORMAT = "[{severity}] [{time}] [{name}]: {message}"  # rcutils' default


@contextlib.contextmanager
def log_lines_clear_of_progress_bars():
    """On a terminal, a log line written while a progress bar is drawn gets a line of its own,
    the bar drawn again below it: Python's through tqdm.write, ROS's by clearing the terminal's
    line first (rcutils reads its format at a process's first rclpy.init; processes started from
    this one inherit it, harmlessly)."""
    if not sys.stderr.isatty():
        yield
        return
    ros_format = os.environ.get("RCUTILS_CONSOLE_OUTPUT_FORMAT", ROS_CONSOLE_FORMAT)
    if not ros_format.startswith(CLEAR_LINE):
        os.environ["RCUTILS_CONSOLE_OUTPUT_FORMAT"] = CLEAR_LINE + ros_format
    from tqdm.contrib.logging import logging_redirect_tqdm

    with logging_redirect_tqdm():
        yield


def _user_errors() -> tuple[type[Exception], ...]:
    """What a command reports in one line: bad paths and malformed input, and a ROS domain shared
    with another run (where the harness was loaded; the parser stays light)."""
    harness = sys.modules.get("s2l_slam.harness")
    return (OSError, ValueError) + ((harness.SharedDomainError,) if harness else ())


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="s2l", description="S2L-SLAM: sonar-to-LiDAR SLAM through smoke."
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(f"s2l_slam.commands.{name}").register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    # DDS must stay on loopback whatever the caller's environment says.
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    args = build_parser().parse_args(argv)
    try:
        with log_lines_clear_of_progress_bars():
            return int(args.func(args) or 0)
    except KeyboardInterrupt:
        # what a long command keeps of its work, and how to go on (its parser's `kept`)
        kept = getattr(args, "kept", None)
        print(f"\ns2l {args.command}: stopped" + (f"; {kept}" if kept else ""), file=sys.stderr)
        return 130
    except _user_errors() as err:
        message = str(err).removeprefix(f"{args.command}: ")  # the library's own prefix, said once
        print(f"s2l {args.command}: error: {message}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
