"""Message types by name: rclpy classes for publishing, and a rosbags typestore that knows the
definitions (for MCAP schemas) of the standard ROS 2 Jazzy types and of any installed
interface package, such as s2l_interfaces."""

from __future__ import annotations

import importlib
import os
import sys
from functools import lru_cache
from pathlib import Path

from rosbags.typesys import Stores, TypesysError, get_types_from_msg, get_typestore


def import_message_class(msgtype: str):
    """The rclpy class of 'pkg/msg/Name', or None if that package is not installed."""
    try:
        pkg, kind, name = msgtype.split("/")
        return getattr(importlib.import_module(f"{pkg}.{kind}"), name)
    except (ValueError, ImportError, AttributeError):
        return None


def _share_dirs() -> list[Path]:
    prefixes = [sys.prefix, *os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep)]
    return [Path(p) / "share" for p in prefixes if p]


@lru_cache(maxsize=1)
def typestore():
    return get_typestore(Stores.ROS2_JAZZY)


def ensure_known(msgtype: str, definition: str = "") -> bool:
    """Make sure the typestore knows msgtype, registering its package's .msg files from the
    ament share directories if needed, else its `definition` (a bag's ros2msg schema: the type's
    .msg text and those of the types it uses). False if no definition can be found."""
    store = typestore()
    if msgtype in store.types:
        return True
    if definition and not definition.startswith("=" * 80 + "\nIDL: "):
        try:
            types = get_types_from_msg(definition, msgtype)
            # tried on a fresh store first: a schema that names a type it does not define
            # would leave the shared store with a type it cannot write
            scratch = get_typestore(Stores.ROS2_JAZZY)
            scratch.register({name: t for name, t in types.items() if name not in scratch.types})
            scratch.generate_msgdef(msgtype)
        except TypesysError:  # a schema rosbags cannot read, or an incomplete one: as good as none
            return False
        store.register({name: t for name, t in types.items() if name not in store.types})
        return True
    pkg = msgtype.split("/")[0]
    for share in _share_dirs():
        msg_dir = share / pkg / "msg"
        if msg_dir.is_dir():
            types = {}
            for path in sorted(msg_dir.glob("*.msg")):
                types.update(get_types_from_msg(path.read_text(), f"{pkg}/msg/{path.stem}"))
            store.register(types)
            break
    return msgtype in store.types
