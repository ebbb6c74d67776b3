"""Reading config text within stated bounds, and showing user values in error messages at a bounded length.

A config file (a zoo YAML, ``--conf``) larger than :data:`MAX_CONFIG_BYTES` is refused before it is parsed, and a
YAML document whose aliases expand past :data:`MAX_YAML_NODES` nodes (a "billion laughs" document), or refer to
themselves, is refused after composing and before constructing it: the check walks each distinct node once, so it
takes time in the size of the text, not in the size of the expansion. Anchors and aliases within that bound keep
working, as the shipped configs' merge keys (``<<: *default``) and shared callback entries (``*madps_callback``) need.

:func:`shown` is the ``repr`` of a value cut to :data:`SHOWN_CHARS` characters, for error messages that name a value
read from a file or the command line.
"""

from __future__ import annotations

import reprlib
from pathlib import Path
from typing import Any

import yaml

#: Largest config file read, in bytes (the shipped zoo configs are a few KiB).
MAX_CONFIG_BYTES = 2**20
#: Most YAML nodes a document may hold once its aliases are expanded (each shipped zoo config holds under 500).
MAX_YAML_NODES = 100_000
#: Longest ``repr`` of a user value in an error message, in characters.
SHOWN_CHARS = 120

_REPR = reprlib.Repr()
_REPR.maxstring = SHOWN_CHARS
_REPR.maxother = _REPR.maxlong = SHOWN_CHARS
_REPR.maxlevel = 4
_REPR.maxlist = _REPR.maxtuple = _REPR.maxdict = _REPR.maxset = 8


class InputBoundError(ValueError):
    """Config text past a stated bound (size, alias expansion, nesting); the message names the source and the bound."""


def shown(value: Any) -> str:
    """The ``repr`` of ``value`` at most :data:`SHOWN_CHARS` characters long (``...`` marks what was left out).

    :param value: any value; containers are cut after a few items and levels, so this takes bounded time even on a
        value that shares its parts many times over.
    """
    text = _REPR.repr(value)
    return text if len(text) <= SHOWN_CHARS else text[: SHOWN_CHARS - 3] + "..."


def read_config_text(path: str | Path, what: str = "config file", max_bytes: int = MAX_CONFIG_BYTES) -> str:
    """The UTF-8 text of a config file, reading at most ``max_bytes + 1`` bytes of it.

    :param path: the file.
    :param what: how the file is named in the error message.
    :param max_bytes: the largest size accepted.
    :raises InputBoundError: if the file is larger than ``max_bytes``.
    :raises OSError: if it cannot be read; :raises UnicodeDecodeError: if it is not UTF-8.
    """
    with open(path, "rb") as file:
        data = file.read(max_bytes + 1)
    if len(data) > max_bytes:
        raise InputBoundError(f"{what} {str(path)!r} is larger than {max_bytes} bytes, the most a config may be")
    return data.decode("utf-8")


class _Loader(getattr(yaml, "CSafeLoader", yaml.SafeLoader)):  # type: ignore[misc]
    """PyYAML's safe loader (libyaml's when available); documents are checked by :func:`load_yaml`."""


def load_yaml(text: str, source: str, max_nodes: int = MAX_YAML_NODES, max_bytes: int = MAX_CONFIG_BYTES) -> Any:
    """``yaml.safe_load`` of ``text``, refusing a text over ``max_bytes`` and aliases that expand past ``max_nodes``.

    :param text: the YAML text.
    :param source: what the text is (a file, an option's value), named in error messages.
    :param max_nodes: the most nodes the document may hold with every alias expanded.
    :param max_bytes: the longest text accepted, in UTF-8 bytes.
    :return: the document's value (``None`` for an empty document).
    :raises InputBoundError: past a bound, or on an alias that refers to a node containing it.
    :raises yaml.YAMLError: on text that is not valid YAML.
    """
    if len(text) > max_bytes or len(text.encode("utf-8")) > max_bytes:
        raise InputBoundError(f"{source} is larger than {max_bytes} bytes, the most a config may be")
    loader = _Loader(text)
    try:
        try:
            node = loader.get_single_node()
        except RecursionError:
            raise InputBoundError(f"{source} nests too deeply to be read") from None
        if node is None:
            return None
        _check_expansion(node, source, max_nodes)
        try:
            return loader.construct_document(node)
        except RecursionError:
            raise InputBoundError(f"{source} nests too deeply to be read") from None
    finally:
        loader.dispose()


def _check_expansion(root: yaml.Node, source: str, max_nodes: int) -> None:
    """Refuse a node graph that holds more than ``max_nodes`` nodes with aliases expanded, or a cycle.

    Each distinct node is visited once (an iterative depth-first walk) and its expanded size memoised, so that the
    check is linear in the text even when the expansion is exponential.
    """
    sizes: dict[int, int] = {}
    on_path: set[int] = set()
    stack: list[tuple[yaml.Node, bool]] = [(root, False)]
    while stack:
        node, children_done = stack.pop()
        key = id(node)
        if children_done:
            on_path.discard(key)
            size = 1 + sum(sizes[id(child)] for child in _children(node))
            if size > max_nodes:
                raise InputBoundError(
                    f"{source} expands past {max_nodes} values through its YAML aliases (&anchor / *alias): refused"
                )
            sizes[key] = size
            continue
        if key in sizes:
            continue
        if key in on_path:
            raise InputBoundError(f"{source} has a YAML alias inside the value it refers to: refused")
        on_path.add(key)
        stack.append((node, True))
        for child in _children(node):
            if id(child) in on_path:
                raise InputBoundError(f"{source} has a YAML alias inside the value it refers to: refused")
            if id(child) not in sizes:
                stack.append((child, False))


def _children(node: yaml.Node) -> list[yaml.Node]:
    if isinstance(node, yaml.SequenceNode):
        return list(node.value)
    if isinstance(node, yaml.MappingNode):
        return [item for pair in node.value for item in pair]
    return []
