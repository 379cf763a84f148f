"""Atomic file output and output folders: a reader never sees a half-written result file.

Each writer writes to a temporary file ``.<name>.<random>.tmp`` in the destination folder
and renames it over the destination (``os.replace`` is atomic on POSIX and Windows), so an
interrupted command leaves either the previous file or the complete new one. The file gets
the mode a plain ``open`` would give it (``0666`` less the umask).

A command writes into an :class:`OutputFolder`: a folder that is missing, empty, or holds
the previous output of the same command, recognised by its manifest :data:`MANIFEST`, which
lists every file the command wrote there. Any other content is refused (nothing of a user's
is deleted or overwritten); files of the previous output that the new one does not write
are removed, and temporary files an interrupted or killed command left behind are cleaned.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import tempfile
import threading
from contextlib import contextmanager
from pathlib import Path

from speedmpc.models.errors import SpeedmpcError

MANIFEST = ".speedmpc-outputs.json"
"""Manifest of an output folder: the command that wrote it and the files it wrote (relative paths)."""
STAGING_PREFIX = ".speedmpc-staging."
"""Prefix of the staging folders an output folder may hold while a command writes into it."""
_TEMPORARY = re.compile(r"\.(?P<name>.+)\.[A-Za-z0-9_]{8}\.tmp")
_OPEN: list[OutputFolder] = []
_HELD_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def _umask() -> int:
    """The process's umask, without changing it (read from ``/proc`` where it can be)."""
    try:
        for line in Path("/proc/self/status").read_text(encoding="ascii").splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _mkstemp(path: Path) -> str:
    """A new temporary file beside ``path`` named ``.<name>.<random>.tmp``, with the umask's mode."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, 0o666 & ~_umask())
    finally:
        os.close(fd)
    return tmp


@contextmanager
def _signals_held():
    """Defer the Python handlers of SIGINT and SIGTERM to the end of the block (in the main thread,
    the only one that runs them): a signal received meanwhile is raised again when it ends."""
    held = {signum: signal.getsignal(signum) for signum in _HELD_SIGNALS}
    held = {signum: handler for signum, handler in held.items() if handler is not None}
    if threading.current_thread() is not threading.main_thread() or not held:
        yield
        return
    received: list[int] = []
    for signum in held:
        signal.signal(signum, lambda signum, frame: received.append(signum))
    try:
        yield
    finally:
        for signum, handler in held.items():
            signal.signal(signum, handler)
        for signum in received:
            signal.raise_signal(signum)


@contextmanager
def _temporary_file(path: Path):
    """Yield a new temporary file beside ``path`` (:func:`_mkstemp`); it is removed on leaving
    unless it was renamed away. The signals that stop a command are held while it is created, so
    that their exception comes only once its name is known."""
    tmp = None
    try:
        with _signals_held():
            tmp = _mkstemp(path)
        yield tmp
    finally:
        if tmp is not None and os.path.exists(tmp):
            os.unlink(tmp)


@contextmanager
def atomic_path(path: str | Path):
    """Yield a temporary path beside ``path``; on success rename it to ``path``.

    On an exception (a signal's included) the temporary file is removed and ``path`` is left
    untouched. A path inside an open :class:`OutputFolder` is entered in its manifest first.
    """
    path = Path(path)
    for folder in _OPEN:
        folder.record(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with _temporary_file(path) as tmp:
        yield Path(tmp)
        os.replace(tmp, path)


def write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically and return the path."""
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return Path(path)


def save_figure(figure, path: str | Path, **savefig_kwargs) -> Path:
    """Save a matplotlib figure to ``path`` atomically (format from the suffix)."""
    path = Path(path)
    with atomic_path(path) as tmp:
        figure.savefig(tmp, format=path.suffix.lstrip("."), **savefig_kwargs)
    return path


def shown(path: str | Path, limit: int = 80) -> str:
    """``path`` quoted for a message, shortened in the middle if longer than ``limit`` characters."""
    text = str(path)
    if len(text) > limit:
        text = f"{text[: limit // 2]}...{text[-limit // 4 :]} ({len(text)} characters)"
    return f"'{text}'"


def _relative(name: str) -> bool:
    """Whether a manifest entry is a plain relative path inside the folder."""
    parts = name.split("/")
    return bool(name) and not name.startswith("/") and all(p not in ("", ".", "..") for p in parts)


class OutputFolder:
    """The output folder of one command, as a context manager around everything the command writes.

    Entering it checks the folder (refusing a file, a folder it cannot write, and a folder
    with content this command did not write there), creates it, and removes temporary files
    of an interrupted earlier run. While it is open, every file written with
    :func:`atomic_path` inside it is entered in the manifest before it is written. On a
    normal exit the files of the previous output that were not written again are removed and
    the manifest lists what was written and :meth:`claim`-ed; after an exception the
    previous files stay and the manifest lists both, and a folder created for nothing is removed.

    Parameters
    ----------
    path : str or Path
        The folder.
    command : str
        The command writing it (e.g. ``"run"``), stored in the manifest.
    option : str
        How the user named the folder, for messages.

    Raises
    ------
    SpeedmpcError
        On entering, if the folder cannot be used (one line naming it and why).
    """

    def __init__(self, path: str | Path, command: str, option: str = "--out"):
        self.path = Path(path)
        self.command, self.option = command, option
        self.previous: set[str] = set()
        self.written: list[str] = []
        self.claimed: set[str] = set()
        self._created: list[Path] = []

    def _error(self, reason: str) -> SpeedmpcError:
        return SpeedmpcError(f"{self.option} {shown(self.path)}: {reason}")

    def __enter__(self) -> OutputFolder:
        try:
            self.previous = self._check()
            self._create()
            self._clean()
        except OSError as exc:
            self._remove_created()
            raise self._error(f"cannot write there: {exc.strerror or exc}") from None
        _OPEN.append(self)
        return self

    def __exit__(self, kind, value, traceback) -> None:
        _OPEN.remove(self)
        if kind is not None:
            self._remove_created()
            return
        for name in sorted(self.previous - set(self.written)):  # claimed files too: they belong to the previous
            self._remove(name)
        if self.written or self.claimed or self.previous:
            self._write_manifest(set(self.written) | self.claimed)
        else:
            self._remove_created()

    # ---------------------------------------------------------------- checks

    def _check(self) -> set[str]:
        """The files of the previous output; raise if the folder holds anything else."""
        path = self.path
        if os.path.lexists(path) and not path.is_dir():
            raise self._error("exists and is not a folder; give a folder (new, empty, or an earlier output)")
        if not path.exists():
            return set()
        owned = self._read_manifest()
        ancestors = {"/".join(n.split("/")[:i]) for n in owned for i in range(1, n.count("/") + 1)}
        foreign = []
        for root, dirs, files in os.walk(path):
            base = Path(root).relative_to(path).as_posix()
            prefix = "" if base == "." else f"{base}/"
            for name in files + [d for d in dirs if (Path(root) / d).is_symlink()]:
                entry = prefix + name
                if entry != MANIFEST and entry not in owned and not self._temporary(entry, owned):
                    foreign.append(entry)
            for name in list(dirs):
                entry = prefix + name
                if (Path(root) / name).is_symlink() or (entry not in ancestors and not self._temporary(entry, owned)):
                    dirs.remove(name)
                    if not (Path(root) / name).is_symlink():
                        foreign.append(entry + "/")
        if foreign:
            more = f" and {len(foreign) - 1} more" if len(foreign) > 1 else ""
            what = f"speedmpc {self.command} did not write (it lists its files in {MANIFEST})"
            raise self._error(
                f"holds {shown(sorted(foreign)[0])}{more}, which {what}; give a new or empty folder, or move them away"
            )
        return owned

    def _read_manifest(self) -> set[str]:
        manifest = self.path / MANIFEST
        if not manifest.exists():
            return set()
        try:
            data = json.loads(manifest.read_text(encoding="utf-8"))
            command, files = data["command"], data["files"]
            if not (isinstance(files, list) and all(isinstance(f, str) and _relative(f) for f in files)):
                raise ValueError("files")
        except (ValueError, KeyError, TypeError, UnicodeDecodeError):
            raise self._error(f"its {MANIFEST} is damaged; move the folder away or give another one") from None
        if command != self.command:
            raise self._error(
                f"holds the output of 'speedmpc {command}', not of 'speedmpc {self.command}'; give another folder"
            )
        return set(files)

    @staticmethod
    def _temporary(entry: str, owned: set[str]) -> bool:
        """Whether ``entry`` is a temporary file of the atomic writer (or a staging folder) of this folder."""
        folder, _, name = entry.rpartition("/")
        match = _TEMPORARY.fullmatch(name)
        if name.startswith(STAGING_PREFIX) and name.endswith(".tmp"):
            return True
        if match is None:
            return False
        target = f"{folder}/{match['name']}" if folder else match["name"]
        return target in owned or target == MANIFEST

    # ---------------------------------------------------------------- changes

    def _create(self) -> None:
        missing = []
        parent = self.path
        while not parent.exists():
            missing.append(parent)
            if parent.parent == parent:
                break
            parent = parent.parent
        for folder in reversed(missing):
            folder.mkdir()
            self._created.append(folder)
        with _temporary_file(self.path / MANIFEST):  # can a file be created there?
            pass

    def _clean(self) -> None:
        for root, dirs, files in os.walk(self.path):
            base = Path(root).relative_to(self.path).as_posix()
            prefix = "" if base == "." else f"{base}/"
            for name in list(dirs):
                if self._temporary(prefix + name, self.previous):
                    shutil.rmtree(Path(root) / name, ignore_errors=True)
                    dirs.remove(name)
            for name in files:
                if self._temporary(prefix + name, self.previous):
                    os.unlink(Path(root) / name)

    def _remove(self, name: str) -> None:
        path = self.path / name
        if path.is_file() or path.is_symlink():
            path.unlink()
        folder = path.parent
        while folder != self.path and folder.is_dir() and not any(folder.iterdir()):
            folder.rmdir()
            folder = folder.parent

    def _remove_created(self) -> None:
        for folder in reversed(self._created):
            try:
                folder.rmdir()
            except OSError:
                break
        self._created = []

    def _write_manifest(self, files: set[str]) -> None:
        text = json.dumps({"command": self.command, "files": sorted(files)}, indent=1) + "\n"
        target = self.path / MANIFEST
        with _temporary_file(target) as tmp:
            Path(tmp).write_text(text, encoding="utf-8")
            os.replace(tmp, target)

    def entry(self, path: str | Path) -> str | None:
        """The manifest entry of ``path`` (relative, ``/``-separated), or ``None`` if it is outside the folder."""
        relative = os.path.relpath(os.path.abspath(path), os.path.abspath(self.path))
        name = Path(relative).as_posix()
        return name if _relative(name) else None

    def record(self, path: str | Path) -> None:
        """Enter ``path`` (a file about to be written inside the folder) in the manifest; ignore other paths."""
        name = self.entry(path)
        if name is None or name in self.written:
            return
        self.written.append(name)
        self._write_manifest(self.previous | set(self.written) | self.claimed)

    def claim(self, names) -> None:
        """Enter files that later steps may create in the folder (e.g. build products) in the manifest."""
        self.claimed |= set(names)
        self._write_manifest(self.previous | set(self.written) | self.claimed)

    @contextmanager
    def staging(self):
        """A temporary folder inside this one to prepare files in (removed afterwards, also by a later run)."""
        tmp = tempfile.mkdtemp(prefix=STAGING_PREFIX, suffix=".tmp", dir=self.path)
        try:
            yield Path(tmp)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)

    def adopt(self, source: Path, name: str) -> Path:
        """Move the file ``source`` (e.g. from :meth:`staging`) to ``name`` in the folder, recorded first."""
        target = self.path / name
        self.record(target)
        os.chmod(source, 0o666 & ~_umask())
        os.replace(source, target)
        return target
