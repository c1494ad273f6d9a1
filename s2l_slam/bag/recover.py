"""Rebuild a valid bag from one whose recorder died (SIGKILL, power loss) or whose file is
damaged, as `ros2 bag reindex` does: every readable message is kept, the topics' offered QoS
comes from the MCAP channel metadata, and a fresh metadata.yaml is written. At most the
unfinished last chunk is lost. The damaged original is kept beside it, never deleted."""

from __future__ import annotations

import shutil
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from s2l_slam.bag.io import BagContents, BagWriter, complete_mcap, mcap_files, read_bag


@dataclass
class RecoveryReport:
    bag: Path
    original: Path
    messages: int
    per_topic: dict[str, int]
    skipped_topics: list[str] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)


def recover_bag(path: str | Path) -> RecoveryReport:
    """Rewrite the bag at `path` from its readable messages; the original folder (or file)
    moves to `<path>.damaged`."""
    path = Path(path)
    files = mcap_files(path)  # not a bag at all: refused before anything is moved
    if path.is_dir() and (path / "metadata.yaml").exists() and all(map(complete_mcap, files)):
        raise ValueError(f"{path}: nothing to recover (its metadata.yaml and every file's MCAP summary are there)")
    original = path.with_name(path.name + ".damaged")
    if original.exists():
        raise FileExistsError(f"{original} exists already: move it away before recovering {path} again")
    bag_dir = path.with_suffix("") if path.suffix == ".mcap" else path
    if bag_dir != path and bag_dir.exists():
        raise FileExistsError(f"{bag_dir} exists already: the recovered bag of {path} would go there")
    shutil.move(path, original)
    contents = BagContents(files=[])
    counts: Counter[str] = Counter()
    skipped: set[str] = set()
    writer = BagWriter(bag_dir)
    try:
        _copy_readable(original, writer, contents, counts, skipped)
        writer.close()
    except BaseException:  # nothing half-done is left: the original goes back where it was
        try:
            writer.close()
        except Exception:  # closing what failed may fail again (a full disk): it is removed anyway
            pass
        shutil.rmtree(bag_dir, ignore_errors=True)
        shutil.move(original, path)
        raise
    return RecoveryReport(
        bag=bag_dir,
        original=original,
        messages=sum(counts.values()),
        per_topic=dict(counts),
        skipped_topics=sorted(skipped),
        problems=contents.problems,
    )


def _copy_readable(original: Path, writer: BagWriter, contents: BagContents, counts: Counter, skipped: set[str]) -> None:
    """Every readable message of `original` into `writer`, and every topic whose type is known."""
    for msg in read_bag(original, contents):
        if msg.topic in skipped:
            continue
        info = contents.topics[msg.topic]
        if msg.topic not in writer.topics and not writer.add_topic(msg.topic, msg.msgtype, info.qos, info.msgdef):
            skipped.add(msg.topic)
            continue
        writer.write(msg.topic, msg.timestamp_ns, msg.data)
        counts[msg.topic] += 1
    for info in contents.topics.values():  # topics that never got a message stay in the bag
        if info.topic not in writer.topics and not writer.add_topic(info.topic, info.msgtype, info.qos, info.msgdef):
            skipped.add(info.topic)
