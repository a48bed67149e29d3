"""Bounded readers for the files a user hands to escooter: scenarios, CSV tables, and the
``manifest.json`` and ``scenario.resolved.yaml`` of an output directory.

Every reader here

* reads regular files only (a FIFO or a device would block or never end), and at most a
  stated number of bytes;
* decodes UTF-8 with or without a byte-order mark;
* for YAML: rejects nesting deeper than :data:`MAX_DEPTH`, aliases that expand to more
  than :data:`MAX_ALIAS_NODES` nodes (a few hundred bytes of "billion laughs" would
  otherwise become gigabytes once validated), recursive aliases, keys that are sequences
  or mappings, a key given twice, and values the YAML constructors cannot build; each as a
  :class:`yaml.YAMLError` with the line and column where the file has it;
* for JSON: rejects nesting deeper than :data:`MAX_DEPTH` as a :class:`ValueError`.

Errors are the exceptions the standard readers raise (``OSError``, ``UnicodeDecodeError``,
``yaml.YAMLError``, ``ValueError``), so a caller keeps its ``except`` clauses.
"""

from __future__ import annotations

import errno
import json
import os
import stat
from pathlib import Path
from typing import Any

import yaml
from yaml.composer import Composer
from yaml.constructor import SafeConstructor
from yaml.events import AliasEvent, MappingStartEvent, SequenceStartEvent
from yaml.nodes import MappingNode, ScalarNode, SequenceNode
from yaml.resolver import Resolver

try:  # libyaml's event parser: about six times faster than the pure-Python one
    from yaml._yaml import CParser as _Parser

    _FAST = True
except ImportError:  # pragma: no cover - PyYAML built without libyaml
    from yaml.parser import Parser as _Parser
    from yaml.reader import Reader as _Reader
    from yaml.scanner import Scanner as _Scanner

    _FAST = False

#: largest scenario (or resolved scenario) file read [bytes]; a resolved scenario holds its
#: tables inline, two tables of MAX_TABLE_ROWS rows take about 21 MB
MAX_YAML_BYTES = 32 * 2**20
#: largest manifest.json read [bytes]
MAX_JSON_BYTES = 16 * 2**20
#: largest CSV table read [bytes]
MAX_CSV_BYTES = 32 * 2**20
#: deepest nesting of mappings and sequences (a scenario needs 5)
MAX_DEPTH = 32
#: nodes that aliases (``*name``) may add to a YAML document, counted with repetition
MAX_ALIAS_NODES = 10_000


def _mib(n: int) -> str:
    return f"{n / 2**20:.0f} MiB"


def read_regular_file(path: str | Path, max_bytes: int) -> bytes:
    """The bytes of a regular file of at most ``max_bytes`` bytes.

    The file is opened without blocking, so a FIFO or a device is refused instead of
    waiting for a writer (or reading forever).

    Raises
    ------
    FileNotFoundError, IsADirectoryError, PermissionError
        As :func:`open` would.
    OSError
        ``errno.EINVAL`` for anything but a regular file, ``errno.EFBIG`` for a file larger
        than ``max_bytes``; ``strerror`` says which.
    """
    p = Path(path)
    fd = os.open(p, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    with os.fdopen(fd, "rb") as fh:
        st = os.fstat(fh.fileno())
        if stat.S_ISDIR(st.st_mode):
            raise IsADirectoryError(errno.EISDIR, "is a directory", str(p))
        if not stat.S_ISREG(st.st_mode):
            kind = ("a FIFO (named pipe)" if stat.S_ISFIFO(st.st_mode) else
                    "a device" if stat.S_ISCHR(st.st_mode) or stat.S_ISBLK(st.st_mode) else
                    "a socket" if stat.S_ISSOCK(st.st_mode) else "not a regular file")
            raise OSError(errno.EINVAL, f"is {kind}, not a regular file", str(p))
        if st.st_size > max_bytes:
            raise OSError(errno.EFBIG, f"is {st.st_size:,} bytes, more than the {_mib(max_bytes)} allowed", str(p))
        data = fh.read(max_bytes + 1)  # files whose size stat does not know (/proc) stop here
    if len(data) > max_bytes:
        raise OSError(errno.EFBIG, f"is more than the {_mib(max_bytes)} allowed", str(p))
    return data


def decode_text(data: bytes) -> str:
    """UTF-8 text, a leading byte-order mark dropped (``UnicodeDecodeError`` otherwise)."""
    return data.decode("utf-8-sig")


def read_text(path: str | Path, max_bytes: int) -> str:
    """The text of a regular UTF-8 file of at most ``max_bytes`` bytes (see :func:`read_regular_file`)."""
    return decode_text(read_regular_file(path, max_bytes))


# ----------------------------------------------------------------------------- YAML


class LimitError(yaml.MarkedYAMLError):
    """A YAML document beyond a limit of this module (depth, aliases, keys, values)."""

    def __init__(self, problem: str, mark=None):
        super().__init__(None, None, problem, mark)


def _kind(node) -> str:
    return "sequence" if isinstance(node, SequenceNode) else "mapping" if isinstance(node, MappingNode) else "value"


class _BoundedComposer(Composer):
    """The PyYAML composer with a depth limit and an alias budget (nodes are composed on
    demand, so the limits stop a hostile file before it is held in memory)."""

    def _init_bounds(self) -> None:
        self._depth = 0
        self._alias_nodes = 0
        self._open_anchors: list[str] = []
        self._sizes: dict[int, int] = {}

    def _expanded_size(self, node) -> int:
        """Nodes of ``node`` with every alias expanded (memoised per node)."""
        key = id(node)
        if key in self._sizes:
            return self._sizes[key]
        if isinstance(node, ScalarNode):
            size = 1
        elif isinstance(node, SequenceNode):
            size = 1 + sum(self._expanded_size(n) for n in node.value)
        else:
            size = 1 + sum(self._expanded_size(k) + self._expanded_size(v) for k, v in node.value)
        self._sizes[key] = size
        return size

    def compose_node(self, parent, index):
        if self.check_event(AliasEvent):
            event = self.peek_event()
            if event.anchor in self._open_anchors:
                raise LimitError(f"alias *{event.anchor} refers to a node that contains it (a recursive "
                                 f"structure); not allowed", event.start_mark)
            target = self.anchors.get(event.anchor)
            if target is not None:
                self._alias_nodes += self._expanded_size(target)
                if self._alias_nodes > MAX_ALIAS_NODES:
                    raise LimitError(f"aliases expand to more than {MAX_ALIAS_NODES:,} nodes (at *{event.anchor}); "
                                     f"write the values out or use fewer aliases", event.start_mark)
            return super().compose_node(parent, index)
        event = self.peek_event()
        nested = isinstance(event, (SequenceStartEvent, MappingStartEvent))
        if nested:
            self._depth += 1
            if self._depth > MAX_DEPTH:
                raise LimitError(f"nested more than {MAX_DEPTH} levels deep", event.start_mark)
        anchor = event.anchor if nested else None
        if anchor is not None:
            self._open_anchors.append(anchor)
        try:
            return super().compose_node(parent, index)
        finally:
            if anchor is not None:
                self._open_anchors.pop()
            if nested:
                self._depth -= 1


class _BoundedConstructor(SafeConstructor):
    """SafeConstructor whose mapping keys are plain values given once, and whose failures
    (a 5,000-digit integer, the 13th month) are YAML errors with the node's position."""

    def construct_object(self, node, deep=False):
        try:
            return super().construct_object(node, deep=deep)
        except yaml.YAMLError:
            raise
        except (ValueError, TypeError, OverflowError, ArithmeticError) as exc:
            raise LimitError(f"cannot read this {_kind(node)} ({_first_line(exc)})", node.start_mark) from None

    def construct_mapping(self, node, deep=False):
        if isinstance(node, MappingNode):
            seen = set()
            for key_node, _ in node.value:
                if key_node.tag == "tag:yaml.org,2002:merge":
                    continue  # "<<: *base": merged keys may be overridden by the explicit ones
                if not isinstance(key_node, ScalarNode):
                    raise LimitError(f"a key must be a name or a number, not a {_kind(key_node)}",
                                     key_node.start_mark)
                key = self.construct_object(key_node, deep=deep)
                try:
                    hash(key)
                except TypeError:
                    raise LimitError(f"a key must be a name or a number, not {type(key).__name__}",
                                     key_node.start_mark) from None
                if key in seen:
                    raise LimitError(f"key {key!r} appears twice", key_node.start_mark)
                seen.add(key)
        return super().construct_mapping(node, deep=deep)


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


if _FAST:
    class BoundedLoader(_BoundedComposer, _Parser, _BoundedConstructor, Resolver):
        """libyaml's event parser with the bounded composer (ahead of libyaml's own in the
        method order) and the bounded safe constructor."""

        def __init__(self, stream):
            _Parser.__init__(self, stream)
            _BoundedComposer.__init__(self)
            _BoundedConstructor.__init__(self)
            Resolver.__init__(self)
            self._init_bounds()
else:  # pragma: no cover
    class BoundedLoader(_Reader, _Scanner, _Parser, _BoundedComposer, _BoundedConstructor, Resolver):
        def __init__(self, stream):
            _Reader.__init__(self, stream)
            _Scanner.__init__(self)
            _Parser.__init__(self)
            _BoundedComposer.__init__(self)
            _BoundedConstructor.__init__(self)
            Resolver.__init__(self)
            self._init_bounds()


def load_yaml(text: str) -> Any:
    """One YAML document, within this module's limits (``yaml.YAMLError`` otherwise)."""
    if len(text) > MAX_YAML_BYTES:
        raise LimitError(f"the text is longer than the {_mib(MAX_YAML_BYTES)} allowed")
    loader = BoundedLoader(text)
    try:
        data = loader.get_single_data()
        if not _depth_ok(data):  # a chain of aliases nests deeper than the text does
            raise LimitError(f"nested more than {MAX_DEPTH} levels deep once its aliases are expanded")
        return data
    except yaml.MarkedYAMLError as exc:
        if "nesting depth" in str(exc.problem):  # libyaml's own limit, met while scanning ahead
            raise LimitError(f"nested more than {MAX_DEPTH} levels deep", exc.problem_mark) from None
        raise
    finally:
        loader.dispose()


def read_yaml_file(path: str | Path) -> Any:
    """A YAML file (regular, at most :data:`MAX_YAML_BYTES`), within this module's limits.

    Raises ``OSError``, ``UnicodeDecodeError`` or ``yaml.YAMLError``.
    """
    return load_yaml(read_text(path, MAX_YAML_BYTES))


# ----------------------------------------------------------------------------- JSON


def _depth_ok(data: Any) -> bool:
    """Whether ``data`` nests at most MAX_DEPTH containers deep (iteratively, no recursion)."""
    stack = [(data, 1)]
    while stack:
        node, depth = stack.pop()
        if isinstance(node, (dict, list)):
            if depth > MAX_DEPTH:
                return False
            children = node.values() if isinstance(node, dict) else node
            stack.extend((c, depth + 1) for c in children if isinstance(c, (dict, list)))
    return True


def load_json(text: str) -> Any:
    """A JSON document nested at most :data:`MAX_DEPTH` deep (``ValueError`` otherwise)."""
    if len(text) > MAX_JSON_BYTES:
        raise ValueError(f"the text is longer than the {_mib(MAX_JSON_BYTES)} allowed")
    try:
        data = json.loads(text)
    except RecursionError:
        raise ValueError(f"nested more than {MAX_DEPTH} levels deep") from None
    if not _depth_ok(data):
        raise ValueError(f"nested more than {MAX_DEPTH} levels deep")
    return data


def read_json_file(path: str | Path) -> Any:
    """A JSON file (regular, at most :data:`MAX_JSON_BYTES`), nested at most :data:`MAX_DEPTH` deep.

    Raises ``OSError``, ``UnicodeDecodeError`` or ``ValueError``.
    """
    return load_json(read_text(path, MAX_JSON_BYTES))
