"""rosbag2 bags with MCAP storage: writing through rosbags, and a tolerant reader.

The reader goes through a file's chunk index in log-time order (as rosbag2's MCAP plugin
does), leaving out a chunk that cannot be read; a file without an index (its recorder was
killed) is streamed in file order up to its first unreadable record. What it could not read is
reported, naming the file.
"""

from __future__ import annotations

import io
import logging
import struct
from collections.abc import Iterator, Sequence
from collections import Counter
from dataclasses import dataclass, field, replace
from pathlib import Path

import yaml
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.reader import make_message_queue, make_reader
from mcap.records import Channel, Chunk, ChunkIndex, Message, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from rosbags.interfaces import Qos
from rosbags.rosbag2 import ReaderError
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode
from rosbags.rosbag2.metadata import parse_qos

from s2l_slam.bag.types import ensure_known, typestore

log = logging.getLogger(__name__)
# What reading a damaged MCAP file raises (struct.error: a record cut off inside its fields;
# zstd's and lz4's decompressors: a chunk whose data is damaged).
_UNREADABLE = (McapError, ValueError, EOFError, OSError, struct.error, zstandard.ZstdError, RuntimeError)


class BagError(RuntimeError):
    pass


WRITER_MARK = "s2l_slam.recorded"
"""A key of metadata.yaml's custom_data in every bag BagWriter writes."""


def written_here(path: str | Path) -> bool:
    """Whether `path` is a bag folder BagWriter wrote: its metadata.yaml carries WRITER_MARK,
    and it holds nothing but that file and MCAP files."""
    path = Path(path)
    meta = path / "metadata.yaml"
    if not meta.is_file() or not all(f.is_file() and (f == meta or f.suffix == ".mcap") for f in path.iterdir()):
        return False
    try:
        info = yaml.safe_load(meta.read_text())["rosbag2_bagfile_information"]
    except (yaml.YAMLError, UnicodeDecodeError, KeyError, TypeError):
        return False
    return WRITER_MARK in (info.get("custom_data") or {})


class BagWriter:
    """A rosbag2 bag (metadata.yaml version 9) with MCAP storage and, by default, zstd chunk
    compression. Messages are CDR bytes, as a raw rclpy subscription delivers them."""

    def __init__(self, path: str | Path, *, compress: bool = True) -> None:
        self.path = Path(path)
        self._writer = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        self._writer.set_custom_data(WRITER_MARK, "1")  # `s2l demo` replaces only bags that say so
        if compress:
            self._writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        self._writer.open()
        self._connections: dict[str, object] = {}

    def add_topic(self, topic: str, msgtype: str, qos: Sequence[Qos] = (), definition: str = "") -> bool:
        """Add a topic; False (and nothing added) if its type has no known definition (neither
        installed nor `definition`, the ros2msg schema a bag carries)."""
        if topic in self._connections:
            return True
        if not ensure_known(msgtype, definition):
            return False
        self._connections[topic] = self._writer.add_connection(
            topic, msgtype, typestore=typestore(), offered_qos_profiles=list(qos)
        )
        return True

    def write(self, topic: str, timestamp_ns: int, data: bytes) -> None:
        self._writer.write(self._connections[topic], timestamp_ns, data)

    @property
    def topics(self) -> list[str]:
        return list(self._connections)

    def close(self) -> None:
        self._writer.close()


@dataclass(frozen=True)
class TopicInfo:
    topic: str
    msgtype: str
    qos: list[Qos]
    msgdef: str
    count: int | None = None  # messages, from the MCAP summaries; None where a file has none (damaged)


@dataclass(frozen=True)
class BagMessage:
    topic: str
    msgtype: str
    timestamp_ns: int
    data: bytes


@dataclass
class BagContents:
    """What a bag holds, as far as it could be read."""

    files: list[Path]
    topics: dict[str, TopicInfo] = field(default_factory=dict)
    problems: list[str] = field(default_factory=list)


MCAP_MAGIC = b"\x89MCAP0\r\n"  # how every MCAP file begins (the format's specification)
ZSTD_MAGIC = b"\x28\xb5\x2f\xfd"  # ... and every zstd frame


def mcap_files(path: str | Path, problems: list[str] | None = None) -> list[Path]:
    """The MCAP files of a bag, in recording order: those listed in metadata.yaml, else every
    *.mcap in the folder by its split number (b_2 before b_10); a path to one .mcap file is that
    file. A file with nothing readable in it (empty, or no MCAP at all: a sqlite3 bag, a bag
    compressed file by file) is left out, the reason appended to `problems` (logged once where
    none is given); a ValueError, naming why, where no file is left."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"bag not found: {path}")
    files, unreadable = [], []
    for file in [path] if path.is_file() else _listed_files(path):
        why = _unreadable(file)
        if why is None:
            files.append(file)
        else:
            unreadable.append(f"{file}: {why}")
    if not files:
        raise ValueError(unreadable[0] if len(unreadable) == 1 else "no readable MCAP file: " + "; ".join(unreadable))
    for problem in unreadable:
        if problems is not None:
            problems.append(problem)
        elif problem not in _SAID:
            _SAID.add(problem)
            log.warning("%s; the bag's other files are read", problem)
    return files


_SAID: set[str] = set()  # the unreadable files logged so far


def _unreadable(file: Path) -> str | None:
    """Why nothing can be read from `file`, or None where it is an MCAP file."""
    with file.open("rb") as stream:
        start = stream.read(16)
    if start.startswith(MCAP_MAGIC):
        return None
    if not start:
        # rosbags writes its first 1 MiB chunk, and the file's start with it, at once
        return ("empty: its writer stopped before it wrote anything (a recorder killed within its first MiB "
                "of messages, or just after it split the bag); there is nothing in it to read")
    convert = "convert the bag with `rosbags-convert --src IN --dst OUT --dst-storage mcap` (in the venv)"
    if start.startswith(b"SQLite format 3"):
        return f"a sqlite3 bag file, not MCAP: {convert}"
    if start.startswith(b"#ROSBAG V2.0"):
        return f"a ROS 1 bag, not a rosbag2 MCAP one: {convert}"
    if start.startswith(ZSTD_MAGIC):
        return f"compressed file by file (zstd; rosbag2's compression_mode FILE), not MCAP: decompress it (zstd -d) or {convert}"
    return "not an MCAP file (it does not begin with the MCAP magic)"


def _split_order(file: Path) -> tuple:
    """Sort key of a bag's files: rosbag2 numbers its splits b_0, b_1, ..., b_10 (.mcap, or
    .mcap.zstd compressed file by file)."""
    bare = file.name.split(".", 1)[0]
    stem, _, number = bare.rpartition("_")
    return (stem, int(number), file.name) if number.isdigit() else (bare, -1, file.name)


def _listed_files(path: Path) -> list[Path]:
    meta = path / "metadata.yaml"
    if meta.exists():
        try:
            info = yaml.safe_load(meta.read_text())["rosbag2_bagfile_information"]
            files = [path / f for f in info["relative_file_paths"]]
            if all(f.exists() for f in files):
                return files
        except (yaml.YAMLError, KeyError, TypeError):
            pass
    # the other storage's and compressed files too, so that each is named for what it is
    files = sorted([*path.glob("*.mcap"), *path.glob("*.mcap.zstd"), *path.glob("*.db3")], key=_split_order)
    if not files:
        raise FileNotFoundError(f"no .mcap file in bag folder {path}")
    return files


def read_bag(path: str | Path, contents: BagContents | None = None) -> Iterator[BagMessage]:
    """Yield the bag's messages, file by file: in log-time order through a file's chunk index,
    leaving out a chunk that cannot be read, or, in a file without one, in file order up to its
    first unreadable record. Each problem (naming the file) is appended to `contents.problems`
    for the caller to report, or logged where the caller passes no `contents`."""
    quiet = contents is not None
    contents = contents if contents is not None else BagContents(files=[])
    contents.files = mcap_files(path, contents.problems)

    def report(problem: str) -> None:
        contents.problems.append(problem)
        if not quiet:
            log.warning(problem)

    for file in contents.files:
        try:
            with file.open("rb") as stream:
                summary = make_reader(stream).get_summary()
        except _UNREADABLE:
            summary = None
        if summary is not None and summary.chunk_indexes:
            yield from _read_indexed(file, summary, contents, report)
        else:
            yield from _read_stream(file, contents, report)


def _read_indexed(file: Path, summary, contents: BagContents, report) -> Iterator[BagMessage]:
    """A file's messages in log-time order through its chunk index (chunks decompressed as the
    time reaches them, as mcap's own reader does); an unreadable chunk is reported and skipped."""
    for channel in summary.channels.values():
        _add_topic_info(contents, channel, summary.schemas.get(channel.schema_id))
    queue = make_message_queue(log_time_order=True)
    for index in summary.chunk_indexes:
        queue.push(index)
    with file.open("rb") as stream:
        while queue:
            item = queue.pop()
            if not isinstance(item, ChunkIndex):
                channel, message = item[0][1:]
                yield BagMessage(channel.topic, contents.topics[channel.topic].msgtype, message.log_time, message.data)
                continue
            try:
                # no more than the index says the chunk holds: a damaged length field must not ask
                # for gigabytes
                stream.seek(item.chunk_start_offset)
                record = stream.read(item.chunk_length)
                records = breakup_chunk(Chunk.read(ReadDataStream(io.BytesIO(record[1 + 8:]))), validate_crc=True)
            except (*_UNREADABLE, OverflowError, MemoryError) as err:
                report(f"{file}: the chunk at byte {item.chunk_start_offset} is unreadable ({type(err).__name__}: "
                       f"{err}): its messages, from {item.message_start_time * 1e-9:.3f} to "
                       f"{item.message_end_time * 1e-9:.3f} s, are left out")
                continue
            for position, record in enumerate(records):
                if isinstance(record, Message) and record.channel_id in summary.channels:
                    queue.push(((None, summary.channels[record.channel_id], record), item.chunk_start_offset, position))


def _read_stream(file: Path, contents: BagContents, report) -> Iterator[BagMessage]:
    """A file's messages in file order, up to its first unreadable record."""
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    count = 0
    try:
        with file.open("rb") as stream:
            for record in StreamReader(stream, validate_crcs=True).records:
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
                    _add_topic_info(contents, record, schemas.get(record.schema_id))
                elif isinstance(record, Message):
                    channel = channels.get(record.channel_id)
                    if channel is None:
                        raise BagError(f"message on undeclared channel {record.channel_id}")
                    count += 1
                    yield BagMessage(channel.topic, contents.topics[channel.topic].msgtype, record.log_time, record.data)
    except (BagError, *_UNREADABLE) as err:
        report(f"{file}: unreadable after {count} messages ({type(err).__name__}: {str(err) or 'truncated'})")


def read_topic(path: str | Path, topic: str) -> list[BagMessage]:
    """One topic's messages, file by file: through a file's MCAP index where it has one (only
    the chunks holding the topic are read), else by reading the file through (read_bag)."""
    messages = []
    for file in mcap_files(path):
        try:
            with file.open("rb") as stream:
                found = [BagMessage(channel.topic, schema.name if schema else "", message.log_time, message.data)
                         for schema, channel, message in make_reader(stream).iter_messages(topics=[topic])]
        except _UNREADABLE:
            found = [m for m in read_bag(file, BagContents(files=[])) if m.topic == topic]  # the damage is the player's to report
        messages += found
    return messages


def complete_mcap(file: Path) -> bool:
    """Whether an MCAP file was closed properly: it ends in its summary (a recorder killed
    mid-run leaves none)."""
    try:
        with file.open("rb") as stream:
            return make_reader(stream).get_summary() is not None
    except _UNREADABLE:
        return False


def bag_topics(path: str | Path) -> dict[str, TopicInfo]:
    """Every topic of a bag, from the MCAP summaries, or by reading a damaged file through
    (whose damage is left to the reader of its messages to report)."""
    contents = BagContents(files=[])
    counts: Counter | None = Counter()  # None once a file has no statistics to count from
    for file in mcap_files(path):
        try:
            with file.open("rb") as stream:
                summary = make_reader(stream).get_summary()
        except _UNREADABLE:
            summary = None
        if summary is None or summary.statistics is None:
            counts = None
        if summary is None:
            for _ in read_bag(file, contents):
                pass
            continue
        for channel in summary.channels.values():
            _add_topic_info(contents, channel, summary.schemas.get(channel.schema_id))
            if counts is not None:
                counts[channel.topic] += summary.statistics.channel_message_counts.get(channel.id, 0)
    if counts is None:
        return contents.topics
    return {topic: replace(info, count=counts[topic]) for topic, info in contents.topics.items()}


def check_topics(bag, wanted: list[tuple[str, str, str, bool]]) -> dict:
    """Before playing: each (topic, type, option, required) is in the bag with that type.
    Returns the bag's topics."""
    found = bag_topics(bag)
    if found and all(info.count == 0 for info in found.values()):
        raise ValueError(f"{bag}: holds no messages")
    for topic, msgtype, option, required in wanted:
        info = found.get(topic)
        if info is not None and info.msgtype != msgtype:
            raise ValueError(f"{bag}: {topic} ({option}) is {info.msgtype}, not {msgtype}")
        if required and (info is None or info.count == 0):
            same = sorted(t for t, i in found.items() if i.msgtype == msgtype and i.count != 0) or ["none"]
            raise ValueError(f"{bag}: has no {'message on ' if info else ''}{topic} ({option}); its "
                             f"{msgtype.split('/')[-1]} topics with messages: {', '.join(same)}")
    return found


def _add_topic_info(contents: BagContents, channel: Channel, schema: Schema | None) -> None:
    qos_text = channel.metadata.get("offered_qos_profiles", "")
    try:
        qos = parse_qos(qos_text) if qos_text else []
    except (ReaderError, TypeError, KeyError, ValueError) as err:  # another tool's metadata, malformed
        problem = f"{channel.topic}: its offered_qos_profiles cannot be read ({err}): taken as unknown"
        if problem not in contents.problems:
            contents.problems.append(problem)
        qos = []
    contents.topics[channel.topic] = TopicInfo(
        topic=channel.topic,
        msgtype=schema.name if schema else "",
        qos=qos,
        msgdef=schema.data.decode() if schema else "",
    )
