"""Bounded reads: every file the daemon or a tool reads is checked before it is read.

A path must name a regular file (a FIFO would block the reader forever, a device such
as ``/dev/zero`` never ends) no larger than the reader's limit; it is opened with
``O_NONBLOCK`` so that even opening a FIFO cannot block. An ``.npz`` archive (policy
files, flight-log chunks) is checked member by member from its headers before anything
is inflated: the zip header's uncompressed size (the inflater never produces more than
it, so a deflate bomb is refused before it costs memory) and the ``.npy`` header's shape
and dtype against that size (a header claiming 10^11 elements is refused, not
allocated). Every refusal is a :class:`FileRefused` with one line that names the file.
"""

from __future__ import annotations

import io
import math
import os
import stat
import zipfile
import zlib
from pathlib import Path

import numpy as np


class FileRefused(ValueError):
    """A file that is not read: wrong type, too large, malformed. One line, names the file."""


def _describe_mode(mode: int) -> str:
    if stat.S_ISDIR(mode):
        return "a directory"
    if stat.S_ISFIFO(mode):
        return "a FIFO"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return "not a regular file"


def read_bytes(path: str | os.PathLike[str], max_bytes: int, what: str = "file") -> bytes:
    """The contents of the regular file ``path``, at most ``max_bytes`` long."""
    p = Path(path)
    try:
        fd = os.open(p, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except FileNotFoundError:
        raise FileRefused(f"{what} {p}: file not found") from None
    except IsADirectoryError:
        raise FileRefused(f"{what} {p}: is a directory, not a file") from None
    except OSError as exc:
        raise FileRefused(f"{what} {p}: cannot open: {exc.strerror}") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise FileRefused(f"{what} {p}: is {_describe_mode(st.st_mode)}, not a regular file")
        if st.st_size > max_bytes:
            raise FileRefused(
                f"{what} {p}: {st.st_size} bytes, larger than the {max_bytes} bytes allowed"
            )
        os.set_blocking(fd, True)
        with os.fdopen(fd, "rb", closefd=False) as fh:
            data = fh.read(max_bytes + 1)
    except OSError as exc:
        raise FileRefused(f"{what} {p}: cannot read: {exc.strerror}") from None
    finally:
        os.close(fd)
    if len(data) > max_bytes:  # grew while being read
        raise FileRefused(f"{what} {p}: larger than the {max_bytes} bytes allowed")
    return data


def read_text(path: str | os.PathLike[str], max_bytes: int, what: str = "file") -> str:
    """The UTF-8 text of the regular file ``path``, at most ``max_bytes`` long."""
    data = read_bytes(path, max_bytes, what)
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise FileRefused(f"{what} {path}: not UTF-8 text (byte {exc.start})") from None


def _member_array(zf: zipfile.ZipFile, info: zipfile.ZipInfo, where: str) -> np.ndarray:
    """One ``.npy`` member, its header checked against the member's declared size first."""
    with zf.open(info) as fp:
        try:
            version = np.lib.format.read_magic(fp)
            if version == (1, 0):
                shape, fortran, dtype = np.lib.format.read_array_header_1_0(fp)
            elif version in ((2, 0), (3, 0)):
                shape, fortran, dtype = np.lib.format.read_array_header_2_0(fp)
            else:
                raise FileRefused(f"{where}: unsupported .npy version {version}")
        except FileRefused:
            raise
        except ValueError as exc:
            raise FileRefused(f"{where}: bad .npy header: {exc}") from None
        if dtype.hasobject:
            raise FileRefused(f"{where}: object arrays are not allowed")
        count = math.prod(shape)
        need = count * dtype.itemsize
        if need > info.file_size:
            raise FileRefused(
                f"{where}: the header claims {count} elements of {dtype.itemsize} bytes, "
                f"the member holds {info.file_size} bytes"
            )
        buf = fp.read(need)
    if len(buf) != need:
        raise FileRefused(f"{where}: truncated ({len(buf)} of {need} bytes)")
    arr = np.frombuffer(buf, dtype=dtype, count=count)
    return arr.reshape(shape, order="F" if fortran else "C").copy()


def load_npz(
    path: str | os.PathLike[str],
    max_file_bytes: int,
    max_member_bytes: int,
    max_total_bytes: int,
    max_members: int = 256,
    what: str = "archive",
) -> dict[str, np.ndarray]:
    """The arrays of an ``.npz`` archive, every member checked before it is inflated."""
    data = read_bytes(path, max_file_bytes, what)
    where = f"{what} {path}"
    # a damaged header may name a zip version or method zipfile does not implement
    try:
        zf = zipfile.ZipFile(io.BytesIO(data))
    except (zipfile.BadZipFile, ValueError, EOFError, NotImplementedError) as exc:
        raise FileRefused(f"{where}: not an .npz archive ({exc})") from None
    out: dict[str, np.ndarray] = {}
    with zf:
        infos = zf.infolist()
        if len(infos) > max_members:
            raise FileRefused(f"{where}: {len(infos)} members, more than {max_members}")
        total = 0
        for info in infos:
            name = info.filename
            member = f"{where}: member {name!r}"
            if not name.endswith(".npy") or info.is_dir():
                raise FileRefused(f"{member}: not an .npy array")
            if info.file_size > max_member_bytes:
                raise FileRefused(
                    f"{member} inflates to {info.file_size} bytes, more than the "
                    f"{max_member_bytes} allowed"
                )
            total += info.file_size
            if total > max_total_bytes:
                raise FileRefused(f"{where}: inflates to more than {max_total_bytes} bytes")
            key = name[: -len(".npy")]
            if key in out:
                raise FileRefused(f"{member}: appears twice")
            try:
                out[key] = _member_array(zf, info, member)
            except (zipfile.BadZipFile, zlib.error, EOFError, OSError, NotImplementedError) as exc:
                raise FileRefused(f"{member}: damaged ({exc})") from None
    return out


def output_file_problem(path: str | os.PathLike[str]) -> str | None:
    """Why ``path`` cannot be written as a new or replaced file, or None: it names a
    directory, or its folder does not exist or is not writable."""
    p = Path(path)
    if p.is_dir():
        return f"{p} is a directory, not a file"
    if p.exists() and not p.is_file():
        return f"{p} exists and is not a regular file"
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        return f"folder {parent} does not exist"
    if not os.access(parent, os.W_OK | os.X_OK):
        return f"folder {parent} is not writable"
    return None


def output_dir_problem(path: str | os.PathLike[str]) -> str | None:
    """Why ``path`` cannot be written into as a directory, or None: it exists and is no
    writable directory, or it does not exist and its folder is missing or not writable."""
    p = Path(path)
    if p.exists():
        if not p.is_dir():
            return f"{p} exists and is not a directory"
        return None if os.access(p, os.W_OK | os.X_OK) else f"{p} is not writable"
    parent = p.parent
    if not parent.is_dir():
        return f"folder {parent} does not exist"
    if not os.access(parent, os.W_OK | os.X_OK):
        return f"folder {parent} is not writable"
    return None
