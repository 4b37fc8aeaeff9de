"""Files a reader can trust: atomic writes, content digests and output directories.

A file written through :func:`atomic_path` (or :func:`write_text` / :func:`write_json`) is
written to a temporary file in the same directory and renamed over the target when complete,
so a reader sees the old file or the new one, never an empty or half-written one, and a
process killed mid-write leaves the old file in place. :func:`digest_arrays` hashes arrays by
content (names, dtypes, shapes and bytes), so the same arrays give the same digest whether
they come from memory or from a file. :func:`prepare_directory` refuses to write into a
directory another run has filled, unless told to clear it. :func:`stored_floats` and
:func:`widened_floats` store a tree of weights in half precision and widen it back.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import secrets
import shutil
import zipfile
import zlib
from typing import Any, Iterator, Mapping

import numpy as np


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[str]:
    """A temporary path beside ``path`` (same directory and suffix, so writers that pick the
    format from the name still do); on a clean exit it is flushed to disk and renamed onto
    ``path``, on an error removed. The directory must exist.

        with atomic_path("out/episodes.npz") as tmp:
            np.savez(tmp, ...)
    """
    path = os.fspath(path)
    directory, name = os.path.split(os.path.abspath(path))
    tmp = os.path.join(directory, f".{name}.{os.getpid()}.{secrets.token_hex(4)}.tmp{os.path.splitext(name)[1]}")
    try:
        yield tmp
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def write_text(path: str | os.PathLike, text: str) -> None:
    """Writes ``text`` (UTF-8) to ``path`` atomically."""
    with atomic_path(path) as tmp, open(tmp, "x", encoding="utf-8") as f:
        f.write(text)


def write_json(path: str | os.PathLike, obj: Any, **dump_kwargs) -> None:
    """Writes ``obj`` as JSON to ``path`` atomically (``dump_kwargs`` go to ``json.dumps``;
    ``indent=1`` unless given)."""
    write_text(path, json.dumps(obj, **{"indent": 1, **dump_kwargs}))


def digest_arrays(arrays: Mapping[str, Any]) -> str:
    """SHA-256 (hex) of named arrays: every name, dtype, shape and the bytes, in name order."""
    h = hashlib.sha256()
    for name in sorted(arrays):
        a = np.ascontiguousarray(np.asarray(arrays[name]))
        h.update(f"{name}|{a.dtype.str}|{a.shape}|".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def digest_file(path: str | os.PathLike) -> str:
    """SHA-256 (hex) of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def read_npz(path: str | os.PathLike, hint: str = "") -> dict[str, np.ndarray]:
    """Every array of the ``.npz`` at ``path``, read in full; a missing, truncated or corrupt
    file raises a ``ValueError`` naming it (``hint``: what to do, appended)."""
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise ValueError(f"{path}: missing" + (f"; {hint}" if hint else ""))
    try:
        with np.load(path) as data:
            return {name: np.asarray(data[name]) for name in data.files}
    except (zipfile.BadZipFile, zlib.error, EOFError, OSError, ValueError, KeyError) as err:
        raise ValueError(f"{path}: cannot be read, the file is truncated or corrupt "
                         f"({type(err).__name__}: {err})" + (f"; {hint}" if hint else "")) from None


def _protected(path: str) -> bool:
    """Directories never cleared: the filesystem root, the home directory, the working
    directory and its ancestors, and any git checkout."""
    real = os.path.realpath(path)
    cwd = os.path.realpath(os.getcwd())
    return (real in (os.path.realpath(os.sep), os.path.realpath(os.path.expanduser("~")))
            or cwd == real or cwd.startswith(real.rstrip(os.sep) + os.sep)
            or os.path.exists(os.path.join(real, ".git")))


def make_directory(path: str | os.PathLike) -> list[str]:
    """Creates ``path`` and its missing parents (an existing directory is kept as it is);
    returns the directories created, outermost first. A file at ``path`` raises ``ValueError``."""
    path = os.path.abspath(os.fspath(path))
    if os.path.exists(path) and not os.path.isdir(path):
        raise ValueError(f"{path}: is a file, not a directory")
    created, parent = [], path
    while not os.path.exists(parent):
        created.append(parent)
        parent = os.path.dirname(parent)
    os.makedirs(path, exist_ok=True)
    return created[::-1]


def prepare_directory(path: str | os.PathLike, overwrite: bool = False, what: str = "--out") -> list[str]:
    """Makes ``path`` an empty directory to write into.

    A missing directory is created (with its parents); an existing empty one is used as it
    is. An existing non-empty one holds another run's files: it is refused with a
    ``ValueError`` naming ``what`` (the flag or argument that gave the path), unless
    ``overwrite``, which empties it first (never the root, home or working directory, nor a
    git checkout). Returns the directories created, outermost first, so that a caller can
    remove them again if its run fails before writing anything.
    """
    path = os.path.abspath(os.fspath(path))
    name = f"{what}={path}" if what.startswith("--") else f"{what} {path}"
    if os.path.exists(path) and not os.path.isdir(path):
        raise ValueError(f"{name}: is a file, not a directory")
    if os.path.isdir(path) and os.listdir(path):
        if not overwrite:
            raise ValueError(f"{name}: exists and is not empty (another run's files); "
                             "pass --overwrite to clear it, or choose a new directory")
        if _protected(path):
            raise ValueError(f"{name}: will not clear the root, home or working directory "
                             "or a git checkout; choose a new directory")
        for entry in os.scandir(path):
            if entry.is_dir(follow_symlinks=False):
                shutil.rmtree(entry.path)
            else:
                os.remove(entry.path)
    return make_directory(path)


STORED_DTYPES = ("float32", "float16")


def stored_floats(tree: Any, dtype: str = "float32") -> Any:
    """``tree`` with every float32 leaf rounded to ``dtype`` (one of :data:`STORED_DTYPES`;
    float16 halves the bytes of weights that must travel or live in the repository); other
    leaves as they are. :func:`widened_floats` undoes it up to the rounding."""
    import jax

    if dtype not in STORED_DTYPES:
        raise ValueError(f"dtype={dtype!r}: must be one of {', '.join(STORED_DTYPES)}")
    return jax.tree.map(lambda x: x.astype(dtype) if x.dtype == np.float32 else x, tree)


def widened_floats(tree: Any) -> Any:
    """``tree`` with every float16 leaf widened to a float32 numpy array; other leaves as they are."""
    import jax

    return jax.tree.map(lambda x: np.asarray(x, np.float32) if x.dtype == np.float16 else x, tree)
