"""One module per `s2l` subcommand. Each defines `register(subparsers)`, which adds its parser
and sets `func` to a callable taking the parsed args and returning an exit code. Heavy imports
(torch, gtsam, rclpy) stay inside the functions so that `s2l --help` is instant."""

import argparse


def positive_int(text: str) -> int:
    """argparse type: a whole number >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def seed_list(text: str) -> list[int]:
    """argparse type: comma-separated seeds (whole numbers >= 0), at least one."""
    try:
        seeds = [int(s) for s in text.split(",") if s.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated whole numbers, got {text!r}") from None
    if not seeds or min(seeds) < 0:
        raise argparse.ArgumentTypeError(f"expected one or more seeds >= 0, got {text!r}")
    return seeds
