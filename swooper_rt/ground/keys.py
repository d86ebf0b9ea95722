"""CURVE key pairs for the ground link: create, load, and resolve authorised keys.

Key files are ZMQ certificates as written by ``zmq.auth.create_certificates``:
``NAME.key`` holds the public key, ``NAME.key_secret`` the public and secret
key (mode 0600). A key in the config is either a z85 public key (40
characters) or the path of such a file, relative to the config's folder.
"""

from __future__ import annotations

import contextlib
import os
import stat
from pathlib import Path

import zmq
import zmq.auth

from swooper_rt.files import FileRefused, read_bytes

Z85_KEY_LENGTH = 40


class KeyFileError(ValueError):
    """A key or key file that cannot be used; the message says which and why."""


def is_z85_key(text: str) -> bool:
    """True if ``text`` is a z85-encoded 32-byte CURVE key."""
    if len(text) != Z85_KEY_LENGTH:
        return False
    try:
        return len(zmq.utils.z85.decode(text.encode("ascii"))) == 32
    except (ValueError, UnicodeEncodeError, KeyError, IndexError):
        return False


def create_keypair(directory: Path, name: str, *, force: bool = False) -> tuple[Path, Path]:
    """Write ``NAME.key`` and ``NAME.key_secret`` (0600) into ``directory``.

    Returns (public file, secret file). Refuses to overwrite an existing pair
    unless ``force``.
    """
    if not name or "/" in name or name.startswith("."):
        raise KeyFileError(f"invalid key name {name!r}")
    directory.mkdir(parents=True, exist_ok=True)
    public, secret = directory / f"{name}.key", directory / f"{name}.key_secret"
    existing = [p for p in (public, secret) if p.exists()]
    if existing and not force:
        raise KeyFileError(f"{existing[0]} exists (use --force to replace it)")
    for p in existing:
        p.unlink()
    old_umask = os.umask(0o077)
    try:
        pub_name, sec_name = zmq.auth.create_certificates(directory, name)
    finally:
        os.umask(old_umask)
    os.chmod(pub_name, 0o644)
    os.chmod(sec_name, 0o600)
    return Path(pub_name), Path(sec_name)


MAX_KEY_FILE_BYTES = 4096
"""Largest key file read (a ZMQ certificate is ~300 bytes)."""


def _load(path: Path) -> tuple[bytes, bytes | None]:
    """(public, secret or None) of a ZMQ certificate file (ZPL ``public-key = "..."`` and
    ``secret-key = "..."`` lines), read bounded: a FIFO or a device is refused unread."""
    try:
        text = read_bytes(path, MAX_KEY_FILE_BYTES, "key file")
    except FileRefused as exc:
        raise KeyFileError(str(exc)) from None
    public = secret = None
    for line in text.splitlines():
        line = line.strip()
        for name in (b"public-key", b"secret-key"):
            if line.startswith(name) and b"=" in line:
                value = line.split(b"=", 1)[1].strip(b" \t'\"")
                if name == b"public-key":
                    public = value
                else:
                    secret = value
    if public is None:
        raise KeyFileError(f"{path} is not a ZMQ certificate: no public-key")
    if not is_z85_key(public.decode("ascii", "replace")):
        raise KeyFileError(f"{path} holds a malformed public key")
    return public, secret


def load_public_key(spec: str, base_dir: Path | None = None) -> bytes:
    """The z85 public key named by ``spec``: a z85 key itself, or a key file path.

    A relative path is resolved against ``base_dir``. A secret key file also
    works (its public half is used).
    """
    spec = spec.strip()
    path = Path(spec).expanduser()
    if base_dir is not None and not path.is_absolute():
        path = base_dir / path
    if is_z85_key(spec) and not path.exists():
        return spec.encode("ascii")
    if not path.exists():
        raise KeyFileError(f"{spec!r} is neither a z85 public key nor an existing key file")
    return _load(path)[0]


def load_secret_keypair(path: Path) -> tuple[bytes, bytes]:
    """(public, secret) z85 keys from a ``.key_secret`` file; refused when other users may
    read or write it (mode ``o+r`` or ``o+w``: ``chmod 0640`` or ``0600`` it)."""
    path = path.expanduser()
    with contextlib.suppress(OSError):
        mode = path.stat().st_mode
        if mode & (stat.S_IROTH | stat.S_IWOTH):
            raise KeyFileError(
                f"{path} is readable or writable by every user (mode {mode & 0o777:04o}): "
                "a secret key must not be; chmod 0640 (or 0600) it"
            )
    public, secret = _load(path)
    if secret is None or not is_z85_key(secret.decode("ascii", "replace")):
        raise KeyFileError(f"{path} holds no secret key (it is a public key file?)")
    return public, secret
