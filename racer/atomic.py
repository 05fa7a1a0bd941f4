"""Atomic, durable file and folder writes: nothing half-written is ever found at the destination.

:func:`atomic_path` writes a file beside its destination, fsyncs it, renames it
into place and fsyncs the folder.

:func:`atomic_dir` writes a whole folder. ``path`` is a relative symlink to one
complete version of it, swapped in one ``rename`` (there is never a moment
without a complete folder at ``path``)::

    checkpoint -> .checkpoint.versions/7      the current version
    .checkpoint.versions/6/                   the previous one, kept until the next write succeeds
    .checkpoint.versions/8.tmp/               a write under way (a crashed one is removed by the next write)

The version kept beside the new one is the one it replaced, unless that one's
files do not have their manifest's sizes (a truncated version a reader fell
back from) and an older kept one does.

Each version carries :data:`MANIFEST` (``MANIFEST.json``), written last:
``{"format": "racer.manifest/1", "files": {relative path: {"size": bytes,
"sha256": hex}}, "links": {relative path: target}}`` for every file and
symlink under it (``/``-separated paths, the manifest itself excluded).
:func:`verify_dir` checks a folder against it; :func:`versions` lists the
complete versions, the current one first, for a reader to fall back on.
Every file, the manifest and the folders are fsynced before the swap, the
parent folder after it.

A folder written before versions existed (a real folder at ``path``, without
a manifest) becomes a version at the first new write, kept as the previous one,
with a manifest written for it then: every folder in ``.NAME.versions/`` has one,
and a reader treats one without as damaged (:func:`in_store`).
"""

from __future__ import annotations

import errno
import hashlib
import json
import os
import shutil
import tempfile
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from dataclasses import asdict, is_dataclass
from pathlib import Path

MANIFEST = "MANIFEST.json"
MANIFEST_FORMAT = "racer.manifest/1"
TMP = ".tmp"
LOW_SPACE = 1024**2  # bytes: a failed write with less than this free on its device ran out of space


class DiskFull(OSError):
    """A write that ran out of space on its device; what it was replacing is intact."""

    def __str__(self) -> str:
        return str(self.strerror)


def _disk_full(error: BaseException, target: Path, folder: Path) -> DiskFull | None:
    """A :class:`DiskFull` naming ``target`` when ``error`` is a write into ``folder`` that ran out of space (an
    ``ENOSPC`` OSError, or a library's own write error, such as torch.save's, with under :data:`LOW_SPACE`
    bytes left on the device), else None. Call it before removing the half-written files."""
    if isinstance(error, DiskFull):
        return None
    try:
        free = shutil.disk_usage(folder).free
    except OSError:
        return None
    nospace = isinstance(error, OSError) and error.errno == errno.ENOSPC
    if not nospace and not (isinstance(error, (OSError, RuntimeError)) and free < LOW_SPACE):
        return None
    return DiskFull(
        errno.ENOSPC,
        f"no space left on the device of {target} ({free // 1024} KiB free) while writing it; what it replaces "
        "is intact. Free some space (or write the run elsewhere) and run again",
    )


@contextmanager
def atomic_path(path: Path) -> Iterator[Path]:
    """A temporary path beside ``path``, fsynced and renamed onto it when the block succeeds (removed otherwise)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=TMP)
    os.close(fd)
    try:
        yield Path(tmp)
        _fsync(tmp)
        os.replace(tmp, path)
        _fsync(path.parent)
    except BaseException as e:
        full = _disk_full(e, path, path.parent)
        if full is not None:
            raise full from e  # the half-written file goes in the finally clause
        raise
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


@contextmanager
def atomic_dir(path: Path) -> Iterator[Path]:
    """A fresh, empty folder; when the block succeeds it gets its :data:`MANIFEST`, is fsynced and becomes
    the version ``path`` links to (the version it replaces is kept, older ones removed); otherwise it is removed.
    """
    path = Path(path)
    store = _store(path)
    store.mkdir(parents=True, exist_ok=True)
    adopted = _adopt_legacy_old(path)
    for entry in store.iterdir():  # writes that crashed
        if entry.name.endswith(TMP):
            _remove(entry)
    link_tmp = path.with_name(f".{path.name}.link{TMP}")
    _remove(link_tmp)
    number = _next_number(store)
    slot = None  # the number of a folder written before versions, once it is one
    if path.is_dir() and not path.is_symlink():
        slot, number = str(number), number + 1
    tmp, final = store / f"{number}{TMP}", store / str(number)
    tmp.mkdir()
    legacy = None
    try:
        yield tmp
        write_manifest(tmp)
        os.rename(tmp, final)
        _fsync(store)
        previous = _current_name(path) or adopted
        os.symlink(os.path.join(store.name, final.name), link_tmp)
        if slot and path.is_dir() and not path.is_symlink():  # written before versions: keep it as the previous
            previous = legacy = slot
            write_manifest(path)  # every stored version has one (it vouches for the folder as read until now)
            os.rename(path, store / legacy)  # (the only moment without `path`, once per such folder)
            _fsync(store)
        os.replace(link_tmp, path)
        _fsync(path.parent)
    except BaseException as e:
        full = _disk_full(e, path, store)
        if legacy and not os.path.lexists(path):
            os.rename(store / legacy, path)
        _remove(tmp)
        _remove(link_tmp)
        if final.exists() and _current_name(path) != final.name:
            _discard(final)
        if not any(store.iterdir()):  # a first write that failed leaves nothing behind
            store.rmdir()
        if full is not None:
            raise full from e
        raise
    keep = _fallback(store, final.name, previous)
    for entry in store.iterdir():
        if entry.name not in (final.name, keep):
            _discard(entry)


def versions(path: Path) -> list[Path]:
    """The complete versions of an :func:`atomic_dir` folder: ``path`` itself first (when it is there), then the
    others in ``.NAME.versions/``, newest first (a fallback for a reader whose current version is damaged)."""
    path = Path(path)
    found = [path] if path.is_dir() else []
    current, store = _current_name(path), _store(path)
    if store.is_dir():
        numbers = sorted((int(e.name) for e in store.iterdir() if e.name.isdigit() and e.is_dir()), reverse=True)
        found += [store / str(n) for n in numbers if str(n) != current]
    old = path.with_name(f".{path.name}.old")  # left by the earlier atomic_dir when it crashed between renames
    if not found and old.is_dir():
        found.append(old)
    return found


# -- the manifest ---------------------------------------------------------------------


def write_manifest(folder: Path) -> dict:
    """Hash and fsync every file under ``folder``, write its :data:`MANIFEST` last, fsync it and the folders."""
    folder = Path(folder)
    files, links = {}, {}
    for rel, full in _walk(folder):
        if full.is_symlink():
            links[rel] = os.readlink(full)
        else:
            size = full.stat().st_size
            files[rel] = {"size": size, "sha256": _sha256(full, sync=True)}
    manifest = {"format": MANIFEST_FORMAT, "files": files, "links": links}
    with open(folder / MANIFEST, "w") as f:
        json.dump(manifest, f, indent=1, sort_keys=True)
        f.flush()
        os.fsync(f.fileno())
    for dirpath, _, _ in os.walk(folder, topdown=False):
        _fsync(dirpath)
    return manifest


def read_manifest(folder: Path) -> dict:
    """``folder``'s :data:`MANIFEST`; FileNotFoundError when it has none, ValueError when it is unreadable."""
    path = Path(folder) / MANIFEST
    if not path.is_file():
        raise FileNotFoundError(f"{folder} has no {MANIFEST}, so it cannot be verified (it was not written by "
                                "racer's atomic_dir, or by a racer older than manifests)")  # fmt: skip
    try:
        manifest = json.loads(path.read_text())
        ok = manifest.get("format") == MANIFEST_FORMAT and isinstance(manifest.get("files"), dict)
    except (ValueError, UnicodeDecodeError, AttributeError):
        ok = False
    if not ok:
        raise ValueError(f"{path} is damaged (not a {MANIFEST_FORMAT} manifest), so {folder} cannot be trusted")
    return manifest


def verify_dir(folder: Path, only: Iterable[str] | None = None) -> dict:
    """Check ``folder`` against its :data:`MANIFEST` (every entry, or the relative paths ``only``); returns it.

    Sizes are compared first (cheap: catches truncation), then sha256 hashes. Raises ValueError naming the
    first damaged, missing or unlisted file; FileNotFoundError when ``folder`` has no manifest.
    """
    folder = Path(folder)
    manifest = read_manifest(folder)
    files, links = manifest["files"], manifest.get("links", {})
    names = sorted(files) if only is None else list(only)
    where = f"the manifest {folder / MANIFEST}"
    for rel in names:
        if rel not in files and rel not in links:
            raise ValueError(f"{folder / rel} is not listed in {where}: the folder is damaged or not the one expected")
    for rel, target in links.items():
        full = folder / rel
        if (only is None or rel in names) and (not full.is_symlink() or os.readlink(full) != target):
            raise ValueError(f"{full} is not the link to {target} that {where} records: the folder is damaged")
    names = [rel for rel in names if rel in files]
    for rel in names:
        full, size = folder / rel, files[rel]["size"]
        if not full.is_file():
            raise ValueError(f"{full} is missing ({where} lists it, {size} bytes): the folder is damaged")
        actual = full.stat().st_size
        if actual != size:
            raise ValueError(f"{full} is {actual} bytes where {where} records {size}: the file was truncated "
                             "or overwritten after it was written")  # fmt: skip
    for rel in names:
        if _sha256(folder / rel) != files[rel]["sha256"]:
            raise ValueError(f"{folder / rel} does not match the sha256 that {where} records: the file was "
                             "damaged or changed after it was written")  # fmt: skip
    return manifest


# -- small writers --------------------------------------------------------------------


def write_text(path: Path, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def write_json(path: Path, data: dict) -> None:
    write_text(path, json.dumps(data, indent=2, default=_plain))


def csv_text(rows: list[dict], columns: list[str] | None = None) -> str:
    """``rows`` as CSV text with a header line: ``columns`` (None: the first row's keys; a row's other keys are
    an error, a missing one an empty cell), lines ended by ``\n``."""
    import csv
    import io

    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=columns if columns is not None else list(rows[0]), lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    return buf.getvalue()


def write_csv(path: Path, rows: list[dict], columns: list[str] | None = None) -> None:
    """:func:`csv_text` of ``rows``, written atomically to ``path``."""
    write_text(path, csv_text(rows, columns))


def _plain(obj):
    if is_dataclass(obj):
        return asdict(obj)
    raise TypeError(f"cannot write {type(obj).__name__} to JSON")


# -- helpers ---------------------------------------------------------------------------


def in_store(folder: Path) -> bool:
    """True when ``folder`` (or what it links to) is a version kept in a ``.NAME.versions/`` folder."""
    parent = Path(os.path.realpath(folder)).parent.name
    return parent.startswith(".") and parent.endswith(".versions")


def _store(path: Path) -> Path:
    """The folder of ``path``'s versions: ``.NAME.versions`` beside it."""
    return path.with_name(f".{path.name}.versions")


def _current_name(path: Path) -> str | None:
    """The version ``path`` links to (its number, as a string), or None."""
    if not path.is_symlink():
        return None
    target = Path(os.readlink(path))
    return target.name if target.parent.name == _store(path).name else None


def _next_number(store: Path) -> int:
    numbers = [int(e.name.removesuffix(TMP)) for e in store.iterdir() if e.name.removesuffix(TMP).isdigit()]
    return max(numbers, default=0) + 1


def _fallback(store: Path, new: str, previous: str | None) -> str | None:
    """The version to keep beside ``new``: ``previous`` (the one it replaced), unless a file of it has the wrong
    size (a damaged version, e.g. the one a reader fell back from) and an older one is whole."""
    others = sorted((e.name for e in store.iterdir() if e.name.isdigit() and e.name != new), key=int, reverse=True)
    candidates = ([previous] if previous in others else []) + [n for n in others if n != previous]
    return next((n for n in candidates if _sizes_match(store / n)), previous)


def _sizes_match(folder: Path) -> bool:
    """Every file its manifest lists is there with its size (no hashing); a folder without a manifest passes."""
    try:
        files = read_manifest(folder)["files"]
    except FileNotFoundError:
        return True
    except ValueError:
        return False
    return all((folder / rel).is_file() and (folder / rel).stat().st_size == f["size"] for rel, f in files.items())


def _adopt_legacy_old(path: Path) -> str | None:
    """The earlier atomic_dir left ``.NAME.tmp`` (always incomplete) and ``.NAME.old`` (the previous folder,
    the only complete one when it crashed between its renames): remove the first, keep the second as a version
    (returns its number)."""
    _remove(path.with_name(f".{path.name}.tmp"))
    old = path.with_name(f".{path.name}.old")
    if old.is_dir() and not old.is_symlink():
        if path.exists():
            _remove(old)
        else:
            store = _store(path)
            number = str(_next_number(store))
            os.rename(old, store / number)
            return number
    return None


def _walk(folder: Path) -> Iterator[tuple[str, Path]]:
    """``(relative path, path)`` of every file and symlink under ``folder`` (symlinks not followed), but the
    manifest."""
    for dirpath, dirnames, filenames in os.walk(folder):
        for name in sorted(dirnames + filenames):
            full = Path(dirpath) / name
            rel = full.relative_to(folder).as_posix()
            if rel != MANIFEST and (full.is_symlink() or name in filenames):
                yield rel, full


def _sha256(path: Path, sync: bool = False) -> str:
    with open(path, "rb") as f:
        digest = hashlib.file_digest(f, "sha256").hexdigest()
        if sync:
            os.fsync(f.fileno())
    return digest


def _fsync(path) -> None:
    """fsync a file or a folder (so a rename into it, or its data, survives a power cut)."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    except OSError as e:  # a file system that cannot fsync a folder: nothing more can be done there
        if e.errno not in (errno.EINVAL, errno.ENOTSUP, errno.EBADF):
            raise
    finally:
        os.close(fd)


def _discard(version: Path) -> None:
    """Remove a version: renamed to a ``.tmp`` name first (atomic), so a remove cut short leaves nothing a
    reader would take for a version, and the next write finishes it."""
    if not version.name.endswith(TMP):
        gone = version.with_name(f"{version.name}.gone{TMP}")
        try:
            os.rename(version, gone)
            version = gone
        except OSError:
            pass
    _remove(version)


def _remove(path: Path) -> None:
    if path.is_symlink() or path.is_file():
        path.unlink()
    elif path.is_dir():
        shutil.rmtree(path, ignore_errors=True)
