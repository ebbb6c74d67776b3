"""Files written whole or not at all, and state files read with one clear error.

:func:`atomic_write` writes to a temporary file in the destination's folder and renames it into place
(:func:`os.replace`, atomic on one file system): a reader, or a run that is killed or runs out of disk while saving,
sees either the previous file or the complete new one, never a partial file under the final name.
:func:`read_npz` reads a ``.npz`` written without pickles and turns every way such a file can be damaged (missing,
truncated, random bytes, pickled entries) into one :class:`StateFileError` naming the file.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

import numpy as np

from sb3_mapd.common.validation import one_line


class StateFileError(ValueError):
    """A state or history file that cannot be used: the one-line message names the file and what is wrong."""


def atomic_write(path: str | Path, write: Callable[[IO[bytes]], Any]) -> Path:
    """Write ``path`` through ``write(handle)`` on a temporary file of the same folder, then rename it into place.

    The folder is created if needed. On any failure (an ``OSError`` of a full disk, an interruption) the temporary
    file is removed and the error raised again; a file already at ``path`` is then left as it was.

    :param path: the final file
    :param write: writes the content to the binary handle it is given (and does not close it)
    :return: ``path`` as a ``Path``
    :raises IsADirectoryError: if ``path`` is an existing folder (nothing is written)
    :raises OSError: when the file cannot be written or renamed
    """
    path = Path(path)
    if path.is_dir():
        raise IsADirectoryError(f"{str(path)!r} is a folder, not a file that can be replaced")
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.chmod(temporary, _new_file_mode())  # mkstemp's 0600 would make the saved file private
        with os.fdopen(fd, "wb") as handle:
            write(handle)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise
    return path


def _new_file_mode() -> int:
    """:return: the mode ``open(path, "w")`` gives a new file: 0666 less the process's umask"""
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


def atomic_write_text(path: str | Path, text: str) -> Path:
    """:func:`atomic_write` of ``text`` in UTF-8.

    :param path: the final file
    :param text: its content
    :return: ``path`` as a ``Path``
    """
    return atomic_write(path, lambda handle: handle.write(text.encode("utf-8")))


def atomic_savez(path: str | Path, compressed: bool = False, **arrays: np.ndarray) -> Path:
    """:func:`numpy.savez` (or ``savez_compressed``) to exactly ``path`` (no suffix added), atomically.

    :param path: the final ``.npz`` file
    :param compressed: deflate the entries
    :param arrays: the entries
    :return: ``path`` as a ``Path``
    """
    save = np.savez_compressed if compressed else np.savez
    return atomic_write(path, lambda handle: save(handle, **arrays))


def read_npz(path: str | Path, kind: str) -> dict[str, np.ndarray]:
    """Every entry of the ``.npz`` at ``path``, read without unpickling anything.

    :param path: the file
    :param kind: what the file should be (e.g. ``"MADPSCallback state"``), named in the error
    :return: the entries
    :raises StateFileError: if the file is missing, is not a ``.npz`` archive, or an entry cannot be read
    """
    path = Path(path)
    if not path.is_file():
        raise StateFileError(f"{kind} file {str(path)!r} does not exist")
    try:
        with np.load(path, allow_pickle=False) as data:
            if not isinstance(data, np.lib.npyio.NpzFile):
                raise ValueError("a single array, not a .npz archive")
            return {key: data[key] for key in data.files}
    except Exception as error:  # noqa: BLE001 - numpy, zipfile and zlib each fail their own way on damaged bytes
        raise StateFileError(
            f"{str(path)!r} is not a readable {kind} file: {type(error).__name__}: {one_line(error, 300)}"
        ) from None


def json_entry(state: dict[str, np.ndarray], key: str, path: str | Path, kind: str, expected: type | tuple[type, ...]) -> Any:
    """The JSON text stored as the 0-d string entry ``key`` of a state file, parsed and type-checked.

    :param state: the entries of the file
    :param key: the entry
    :param path: the file, named in the error
    :param kind: what the file is, named in the error
    :param expected: the type (or types) the parsed value must have
    :return: the parsed value
    :raises StateFileError: if the entry is missing, not a string, not JSON, or not of the expected type
    """
    value = state.get(key)
    if value is None:
        raise StateFileError(f"{str(path)!r} is not a {kind} file: it has no {key!r} entry")
    if value.shape != () or value.dtype.kind != "U":
        raise StateFileError(f"{str(path)!r}: entry {key!r} must be one string, got {value.dtype} of shape {value.shape}")
    try:
        parsed = json.loads(str(value))
    except ValueError as error:
        raise StateFileError(
            f"{str(path)!r}: entry {key!r} is not valid JSON: {type(error).__name__}: {one_line(error, 300)}"
        ) from None
    if not isinstance(parsed, expected):
        raise StateFileError(
            f"{str(path)!r}: entry {key!r} must hold a JSON {_type_names(expected)}, got {type(parsed).__name__}"
        )
    return parsed


def int_entry(state: dict[str, np.ndarray], key: str, path: str | Path, minimum: int = 0, default: int | None = None) -> int:
    """The integer scalar entry ``key`` of a state file, checked to be at least ``minimum``.

    :param state: the entries of the file
    :param key: the entry
    :param path: the file, named in the error
    :param minimum: the smallest allowed value
    :param default: the value when the entry is missing (``None``: the entry is required)
    :return: the value
    :raises StateFileError: if the entry is missing (without a default), not one integer, or below ``minimum``
    """
    value = state.get(key)
    if value is None:
        if default is None:
            raise StateFileError(f"{str(path)!r}: entry {key!r} is missing")
        return default
    if value.shape != () or value.dtype.kind not in "iu":
        raise StateFileError(f"{str(path)!r}: entry {key!r} must be one integer, got {value.dtype} of shape {value.shape}")
    if int(value) < minimum:
        raise StateFileError(f"{str(path)!r}: {key}={int(value)}: expected an integer >= {minimum}")
    return int(value)


def array_entry(
    state: dict[str, np.ndarray], key: str, path: str | Path, kinds: str, shape: tuple[int | None, ...]
) -> np.ndarray:
    """The array entry ``key`` of a state file, checked for its kind of dtype and its shape.

    :param state: the entries of the file
    :param key: the entry
    :param path: the file, named in the error
    :param kinds: allowed dtype kinds (``"iu"`` integers, ``"f"`` floats, ``"b"`` booleans)
    :param shape: the expected shape, ``None`` for a dimension of any size
    :return: the array
    :raises StateFileError: if the entry is missing, of another dtype kind, or of another shape
    """
    value = state.get(key)
    if value is None:
        raise StateFileError(f"{str(path)!r}: entry {key!r} is missing")
    if value.dtype.kind not in kinds:
        raise StateFileError(f"{str(path)!r}: entry {key!r} has dtype {value.dtype}, expected {_kind_names(kinds)}")
    if value.ndim != len(shape) or any(want is not None and got != want for got, want in zip(value.shape, shape)):
        expected = "[" + ", ".join("*" if size is None else str(size) for size in shape) + "]"
        raise StateFileError(f"{str(path)!r}: entry {key!r} has shape {list(value.shape)}, expected {expected}")
    return value


def _kind_names(kinds: str) -> str:
    names = {"i": "integers", "u": "integers", "f": "floats", "b": "booleans"}
    return " or ".join(dict.fromkeys(names[kind] for kind in kinds))


def _type_names(expected: type | tuple[type, ...]) -> str:
    types = expected if isinstance(expected, tuple) else (expected,)
    names = {dict: "object", list: "array", str: "string", int: "integer", float: "number"}
    return " or ".join(names.get(t, t.__name__) for t in types)
