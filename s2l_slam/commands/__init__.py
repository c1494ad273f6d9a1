"""One module per `s2l` subcommand. Each defines `register(subparsers)`, which adds its parser
and sets `func` to a callable taking the parsed args and returning an exit code. Heavy imports
(torch, gtsam, rclpy) stay inside the functions so that `s2l --help` is instant."""

import argparse
import os
from pathlib import Path

# What slam-log and slam-bag write into their --out folder.
SLAM_OUTPUTS = ("trajectory.tum", "map.pgm", "map.yaml", "map.png", "map_path.png")


def positive_int(text: str) -> int:
    """argparse type: a whole number >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


SEED_MAX = 2**63 - 1  # the nodes take their seed as a ROS integer parameter: 64 bits


def seed(text: str) -> int:
    """argparse type: a seed, a whole number from 0 to SEED_MAX."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if not 0 <= value <= SEED_MAX:
        raise argparse.ArgumentTypeError(f"expected a seed from 0 to 2^63 - 1, got {text}")
    return value


def seed_list(text: str) -> list[int]:
    """argparse type: comma-separated seeds (see `seed`), at least one, none twice."""
    try:
        seeds = [seed(s) for s in text.split(",") if s.strip()]
    except argparse.ArgumentTypeError as err:
        raise argparse.ArgumentTypeError(f"{err} in {text!r}") from None
    if not seeds:
        raise argparse.ArgumentTypeError(f"expected one or more comma-separated seeds, got {text!r}")
    twice = given_twice(seeds)
    if twice:
        raise argparse.ArgumentTypeError(f"seed {twice[0]} is given twice in {text!r}")
    return seeds


def given_twice(values: list) -> list:
    """The values that appear more than once, sorted."""
    return sorted({v for v in values if values.count(v) > 1})


def world_file(text: str) -> str:
    """argparse type: a world YAML file, or the name of a shipped one (eval_ring)."""
    if Path(text).exists():
        return text
    from s2l_slam.sim.world import default_world_path

    shipped = sorted(default_world_path().parent.glob("*.yaml"))
    for path in shipped:
        if text in (path.stem, path.name):
            return str(path)
    raise argparse.ArgumentTypeError(f"no such file: {text!r} (nor a shipped world: {', '.join(p.stem for p in shipped)})")


def add_model_option(parser, default: str = "the shipped model") -> None:
    parser.add_argument("--model", help=f"S2L-Net weights (default: {default})")


def add_max_steps_option(parser) -> None:
    parser.add_argument("--max-steps", type=positive_int, metavar="N",
                        help="end each run after N LiDAR scans (0.1 s each; default: the whole route; "
                             "a quick look at a world)")


def check_model_for_world(command: str, model, world, world_path) -> bool:
    """Before a run with S2L-Net: load its weights (a missing or incompatible file is the error
    to report, before anything is written). Returns whether the world was in their training,
    and warns if so: a run there is no held-out measurement."""
    import sys

    from s2l_slam.net.weights import SHIPPED_WEIGHTS, load_weights, seen_world_hashes
    from s2l_slam.sim.world import world_hash

    model = model or SHIPPED_WEIGHTS
    trained_on = world_hash(world) in seen_world_hashes(load_weights(model)[1])
    if trained_on:
        print(f"{command}: warning: {world_path} was used to train {model}; the S2L configurations' results on "
              "it are not held out", file=sys.stderr)
    return trained_on


def check_outputs(outputs, inputs=()) -> None:
    """Before a long run, the errors it would end in: an output that would overwrite one of the
    `inputs` (None ones skipped) or write into one (a bag's folder), that two outputs share (--json
    named as a file --out holds), that is a folder, or whose folder cannot be written."""
    given = {Path(p).resolve() for p in inputs if p}
    written: set[Path] = set()
    for path in map(Path, outputs):
        resolved = path.resolve()
        if resolved in given:
            raise ValueError(f"{path} is one of the inputs: writing it would overwrite it (choose another --out or --json)")
        inside = next((g for g in given if g.is_dir() and g in resolved.parents), None)
        if inside is not None:
            raise ValueError(f"{path} is inside the input {inside}: writing it would change that input "
                             "(choose another --out or --json)")
        if resolved in written:
            raise ValueError(f"{path} would be written twice, as two of the outputs (choose another --out or --json)")
        written.add(resolved)
        if path.is_dir():
            raise ValueError(f"{path} is a folder, not a file to write")
        folder = next(parent for parent in path.resolve().parents if parent.exists())
        if not folder.is_dir() or not os.access(folder, os.W_OK | os.X_OK):
            raise ValueError(f"{path}: cannot write in {folder}")
