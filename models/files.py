"""Input files: bundled files found by name, user files by path, TOML read with one clear error.

The rule for a name or path (a vehicle, scenario or study argument, or a reference inside a
file) is written here once: a text that ends in ``.toml`` or contains ``/`` is a path (a
reference inside a file is relative to that file's folder), anything else is the name of a
bundled file.

Input files are read with :func:`read_input_text`: only a regular file of at most
:data:`MAX_INPUT_BYTES` is read (checked before it is opened, so a device or a FIFO never
blocks), and it must be UTF-8.
"""

from __future__ import annotations

import os
import stat
import tomllib
from importlib import resources
from pathlib import Path

from speedmpc.models.errors import InputFileError

MAX_INPUT_BYTES = 10 * 1024 * 1024
"""Largest input file (vehicle, scenario, study, cycle CSV) that is read [bytes]: 10 MiB."""


def looks_like_path(text: str) -> bool:
    """Whether a name-or-path text names a file path (it ends in ``.toml`` or contains ``/``)."""
    return text.endswith(".toml") or "/" in text


def bundled_names(package: str, folder: str) -> list[str]:
    """Names (file stems) of the ``.toml`` files bundled in ``folder`` of ``package``."""
    files = resources.files(package) / folder
    return sorted(p.name[: -len(".toml")] for p in files.iterdir() if p.name.endswith(".toml"))


def bundled_or_given_path(
    name_or_path: str | Path, package: str, folder: str, error: type[InputFileError], kind: str
) -> Path:
    """The path as given (:func:`looks_like_path`, or an existing file), else the bundled file of that name.

    Parameters
    ----------
    name_or_path : str or Path
    package, folder : str
        Where the bundled files are (``"speedmpc.models"``, ``"vehicles"``).
    error : type
        Raised for a name that is not bundled.
    kind : str
        What the files are, for the message (``"vehicle"``).
    """
    text = str(name_or_path)
    if looks_like_path(text) or Path(text).exists():
        return Path(text)
    names = bundled_names(package, folder)
    if text not in names:
        raise error(text, "", text, f"no bundled {kind} of that name; choose one of {names}")
    return Path(str(resources.files(package) / folder / f"{text}.toml"))


def resolve_reference(name: str, base: Path) -> str | Path:
    """A name-or-path found inside a file: a relative path is taken relative to ``base``; a name as it is."""
    return base / name if looks_like_path(name) and not Path(name).is_absolute() else name


def read_input_text(path: str | Path, error: type[InputFileError], kind: str | None = None) -> str:
    """The text of an input file: a regular UTF-8 file of at most :data:`MAX_INPUT_BYTES`.

    Parameters
    ----------
    path : str or Path
    error : type
        The :class:`~speedmpc.models.errors.InputFileError` raised, naming the file.
    kind : str, optional
        What the file is, for the message (``"cycle file"``); default the error's own.

    Raises
    ------
    InputFileError
        ``error`` for a missing file, one that is not a regular file (a folder, a device,
        a FIFO), one larger than :data:`MAX_INPUT_BYTES`, one that cannot be read, or one
        that is not UTF-8 (naming the byte offset).
    """
    path = Path(path)

    def fail(allowed: str) -> InputFileError:
        return error(path, "", None, allowed) if kind is None else error(path, "", None, allowed, kind)

    try:
        info = os.stat(path)
    except FileNotFoundError:
        raise fail("file not found") from None
    except OSError as exc:
        raise fail(f"cannot be read ({exc.strerror or exc})") from None
    if not stat.S_ISREG(info.st_mode):
        raise fail("cannot be read: not a regular file (a folder, device or pipe is not read)")
    if info.st_size > MAX_INPUT_BYTES:
        raise fail(
            f"cannot be read: {info.st_size} bytes, and an input file must be at most {MAX_INPUT_BYTES} bytes "
            f"({MAX_INPUT_BYTES >> 20} MiB)"
        )
    try:
        with open(path, "rb") as handle:
            data = handle.read(MAX_INPUT_BYTES + 1)
    except OSError as exc:
        raise fail(f"cannot be read ({exc.strerror or exc})") from None
    if len(data) > MAX_INPUT_BYTES:
        raise fail(
            f"cannot be read: an input file must be at most {MAX_INPUT_BYTES} bytes ({MAX_INPUT_BYTES >> 20} MiB)"
        )
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise fail(
            f"cannot be read: byte {exc.start} (0x{data[exc.start]:02x}) is not UTF-8 (the file must be UTF-8)"
        ) from None


def read_toml(path: Path, error: type[InputFileError]) -> dict:
    """Parse a TOML file read by :func:`read_input_text`; any problem raises ``error`` naming the file."""
    text = read_input_text(path, error)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise error(path, "", None, f"is not valid TOML ({exc})") from None
