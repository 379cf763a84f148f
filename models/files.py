"""Input files: bundled files found by name, user files by path, TOML read with one clear error.

The rule for a name or path (a vehicle, scenario or study argument, or a reference inside a
file) is written here once: a text that ends in ``.toml`` or contains ``/`` is a path (a
reference inside a file is relative to that file's folder), anything else is the name of a
bundled file.
"""

from __future__ import annotations

import tomllib
from importlib import resources
from pathlib import Path

from speedmpc.models.errors import InputFileError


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


def read_toml(path: Path, error: type[InputFileError]) -> dict:
    """Parse a TOML file; a missing, unreadable or malformed file raises ``error`` naming it."""
    try:
        return tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise error(path, "", None, "file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise error(path, "", None, f"cannot be read ({exc})") from None
    except tomllib.TOMLDecodeError as exc:
        raise error(path, "", None, f"is not valid TOML ({exc})") from None
