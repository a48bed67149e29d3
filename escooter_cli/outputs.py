"""Everything escooter writes: checked first, written into temporary siblings, renamed into place.

One mechanism for every command that writes (``simulate``/``sweep`` ``--out``, ``report
--out``, ``schema --out``, ``studies copy``):

- :func:`check_path` refuses, with one line naming the option and the path, what may not
  be written: ``.``, ``..`` or an empty name, a path under a regular file, a directory
  the user cannot write in, a read-only target, a symbolic link (escooter never writes
  through a link: give the target itself), a name longer than the file system allows,
  anything existing that is not a regular file (or, for a study, a directory), and an
  existing target without ``--force``.
- :class:`Staging` takes a lock beside each target (``.NAME.lock``, so a second escooter
  process writing the same output is refused at once), removes temporary siblings left by
  a run that was killed (and names what it cannot remove), and gives a temporary sibling
  per target (``.NAME.tmp-PID-NS``) to write into. :meth:`Staging.commit` renames them
  into place. It re-checks each target at the rename: a file or directory that appeared
  meanwhile, or an earlier output that changed (a file added to it, say), is left as it
  is and the commit is refused; a failure part-way puts the earlier outputs back. Any
  ``OSError`` (a full disk, a read-only file system) becomes one line and no temporary
  file is left.

The names of the files in a study's directory are :data:`TABLES`, :data:`NOTES`,
:data:`RESOLVED` and :data:`MANIFEST`: the writers (:func:`write_simulation`,
:func:`write_montecarlo`, :func:`write_sweep`, :func:`write_stability`) and the report's
loader (:mod:`escooter_cli.report.loading`) both take them from here.

A study's directory is replaced in one step, so a failure (or Ctrl-C) leaves the previous
contents untouched and never a half-written CSV; stale files of an earlier run vanish with
it. Every directory carries ``manifest.json`` (format version, tool version, command,
scenario hash, seed, timings, files) that identifies it as ours and lets ``escooter
report`` read it without guessing.
"""

from __future__ import annotations

import errno
import hashlib
import json
import os
import platform
import re
import shutil
import stat
import sys
import time
from contextlib import contextmanager
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Callable, Iterator

from . import __version__, interrupt
from .errors import OutputError

MANIFEST = "manifest.json"
FORMAT_VERSION = 1
TOOL = "escooter"
NAME_MAX = 255       # bytes in one file name, where the file system does not say
PATH_MAX = 4096      # bytes in a path, where the file system does not say
_SUFFIX_ROOM = 40    # bytes a sibling adds to a name: ".tmp-PID-NS"

#: the outputs committed by this process (the command line's Ctrl-C message says so)
written: list[Path] = []


def sha256_file(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 16), b""):
            h.update(chunk)
    return h.hexdigest()


def read_manifest(directory: str | Path) -> dict | None:
    """The manifest of an output directory, or None when there is none (or it is unreadable)."""
    p = Path(directory) / MANIFEST
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) and data.get("tool") == TOOL else None


# ============================================================================ checks


def _where(option: str, path: Path | str) -> str:
    return f"{option} {path}" if option else f"{path}"


def _reason(exc: OSError) -> str:
    return exc.strerror or str(exc)


def _pathconf(directory: Path, name: str, default: int) -> int:
    try:
        value = os.pathconf(directory, name)
    except (OSError, ValueError):
        return default
    return value if value and value > 0 else default


def _nearest_existing(p: Path) -> Path:
    """The closest ancestor of p (p itself excluded) that exists (a dangling link counts)."""
    for a in p.parents:
        if os.path.lexists(a):
            return a
    return Path(p.anchor or ".")


def _what(mode: int) -> str:
    for test, word in ((stat.S_ISDIR, "a directory"), (stat.S_ISREG, "a regular file"), (stat.S_ISFIFO, "a FIFO"),
                       (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
                       (stat.S_ISSOCK, "a socket"), (stat.S_ISLNK, "a symbolic link")):
        if test(mode):
            return word
    return "not a regular file"  # pragma: no cover


def _earlier_output(directory: Path) -> str | None:
    if read_manifest(directory) is None:
        return ("the directory is not empty and is not an earlier escooter output; refusing to write into it "
                "(choose another directory)")
    return None


def _snapshot(path: Path) -> tuple:
    """What is at path, to tell at the rename whether anything changed since the check."""
    st = os.lstat(path)
    head = (stat.S_IFMT(st.st_mode), st.st_ino, st.st_size if not stat.S_ISDIR(st.st_mode) else 0,
            st.st_mtime_ns if not stat.S_ISDIR(st.st_mode) else 0)
    if not stat.S_ISDIR(st.st_mode):
        return (head,)
    entries = []
    for root, dirs, files in os.walk(path):
        for name in sorted(dirs + files):
            p = os.path.join(root, name)
            try:
                s = os.lstat(p)
            except FileNotFoundError:  # pragma: no cover - removed while walking
                continue
            entries.append((os.path.relpath(p, path), stat.S_IFMT(s.st_mode), s.st_ino,
                            0 if stat.S_ISDIR(s.st_mode) else s.st_size,
                            0 if stat.S_ISDIR(s.st_mode) else s.st_mtime_ns))
    return (head, tuple(entries))


def _difference(before: tuple, after: tuple) -> str:
    if len(before) < 2 or len(after) < 2:
        return "replaced"
    b = {e[0]: e for e in before[1]}
    a = {e[0]: e for e in after[1]}
    new = sorted(set(a) - set(b))
    gone = sorted(set(b) - set(a))
    changed = sorted(k for k in set(a) & set(b) if a[k] != b[k])
    parts = []
    for word, names in (("new", new), ("changed", changed), ("removed", gone)):
        if names:
            parts.append(f"{word}: {', '.join(names[:3])}{', ...' if len(names) > 3 else ''}")
    return "; ".join(parts) or "replaced"


class Target:
    """One path to be written: the final path, its kind and what was there at the check.

    ``before`` is None when nothing (or an empty directory) was there, else a snapshot.
    """

    def __init__(self, final: Path, kind: str, before: tuple | None):
        self.final = final
        self.kind = kind
        self.before = before
        self.tmp: Path | None = None


def check_path(path: str | Path, option: str = "--out", kind: str = "dir", force: bool = False,
               replaceable: Callable[[Path], str | None] | None = None) -> Target:
    """Refuse a path escooter may not write; return it as a :class:`Target`.

    Parameters
    ----------
    path : the file or directory to write
    option : the option or argument that named it, for messages (``--out``)
    kind : ``"dir"`` (a study's output directory) or ``"file"``
    force : an existing target may be replaced
    replaceable : for a non-empty directory: None if it may be replaced (with ``force``),
        else the reason why not (default: it must hold an earlier escooter output)

    Raises
    ------
    OutputError : one line, ``<option> <path>: <what is wrong>``
    """
    p = Path(path)
    where = _where(option, p)
    if p.name in ("", ".", ".."):
        what = "a parent directory" if p.name == ".." else "the root directory" if p.is_absolute() \
            else "the current directory"
        raise OutputError(f"{where}: names {what}, which escooter does not write into or replace; give the name "
                          f"of a new {'directory' if kind == 'dir' else 'file'}")
    anchor = _nearest_existing(p)
    name_max = _pathconf(anchor if os.path.isdir(anchor) else Path("."), "PC_NAME_MAX", NAME_MAX)
    path_max = _pathconf(anchor if os.path.isdir(anchor) else Path("."), "PC_PATH_MAX", PATH_MAX)
    missing = [p] + [a for a in p.parents if len(a.parts) > len(anchor.parts)]
    for part in missing:
        size = len(os.fsencode(part.name))
        if size > name_max:
            raise OutputError(f"{_where(option, str(p)[:60] + '...')}: the name {part.name[:40]}... is {size} bytes "
                              f"long; the file system allows at most {name_max}")
    size = len(os.fsencode(os.path.abspath(p)))
    if size >= path_max:
        raise OutputError(f"{_where(option, str(p)[:60] + '...')}: the path is {size} bytes long; the file system "
                          f"allows at most {path_max - 1}")
    # the directory it goes in: must be (or will be created under) a directory we may write in
    if os.path.islink(anchor) and not os.path.exists(anchor):
        raise OutputError(f"{where}: {anchor} is a symbolic link to {os.readlink(anchor)}, which does not exist")
    if not os.path.isdir(anchor):
        raise OutputError(f"{where}: {anchor} is {_what(os.stat(anchor).st_mode)}, not a directory")
    if not os.access(anchor, os.W_OK | os.X_OK):
        ro = _read_only_fs(anchor)
        raise OutputError(f"{where}: cannot write in {anchor} ({'read-only file system' if ro else 'permission denied'})")
    try:
        st = os.lstat(p)
    except FileNotFoundError:
        return Target(p, kind, None)
    except OSError as exc:
        raise OutputError(f"{where}: {_reason(exc)}") from None
    if stat.S_ISLNK(st.st_mode):
        dest = os.readlink(p)
        state = "" if os.path.exists(p) else ", which does not exist"
        raise OutputError(f"{where}: is a symbolic link (to {dest}{state}); escooter does not write through links: "
                          f"give the path itself")
    if kind == "dir":
        if not stat.S_ISDIR(st.st_mode):
            raise OutputError(f"{where}: exists and is {_what(st.st_mode)}, not a directory")
        try:
            empty = not any(os.scandir(p))
        except OSError as exc:
            raise OutputError(f"{where}: cannot read it ({_reason(exc)})") from None
        if empty:
            return Target(p, kind, None)
        why = (replaceable or _earlier_output)(p)
        if why:
            raise OutputError(f"{where}: {why}")
        if not os.access(p, os.W_OK | os.X_OK):
            raise OutputError(f"{where}: holds an earlier escooter output but is read-only; refusing to replace it")
        if not force:
            raise OutputError(f"{where}: holds an earlier escooter output; add --force to replace it")
    else:
        if not stat.S_ISREG(st.st_mode):
            raise OutputError(f"{where}: exists and is {_what(st.st_mode)}; refusing to replace it")
        if not force:
            raise OutputError(f"{where}: exists; add --force to overwrite it")
        if not os.access(p, os.W_OK):
            raise OutputError(f"{where}: is read-only; refusing to overwrite it (make it writable first)")
    return Target(p, kind, _snapshot(p))


def _read_only_fs(p: Path) -> bool:
    try:
        return bool(os.statvfs(p).f_flag & os.ST_RDONLY)
    except (OSError, AttributeError):  # pragma: no cover
        return False


def check_output_dir(out: str | Path, force: bool) -> Path:
    """Refuse a study directory we may not replace (see :func:`check_path`); return it as a Path.

    An absent or empty directory is fine. A non-empty one must hold an earlier escooter
    output (a manifest) and ``force`` must be given.
    """
    return check_path(out, "--out", "dir", force).final


# ============================================================================ siblings and locks


def _stem(path: Path) -> str:
    """The hidden prefix of path's siblings, short enough for any suffix we add."""
    name = path.name
    raw = os.fsencode(name)
    if len(raw) + 1 + _SUFFIX_ROOM <= NAME_MAX:
        return f".{name}"
    digest = hashlib.sha256(raw).hexdigest()[:10]
    cut = os.fsdecode(raw[:NAME_MAX - 1 - _SUFFIX_ROOM - 11])
    return f".{cut}~{digest}"


def temp_sibling(path: Path, tag: str) -> Path:
    """A hidden, unique sibling of path (".NAME.TAG-PID-NS") for writing before a rename."""
    return path.with_name(f"{_stem(path)}.{tag}-{os.getpid()}-{time.monotonic_ns()}")


def _lock_path(path: Path) -> Path:
    return path.with_name(f"{_stem(path)}.lock")


def _pid_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _remove(p: Path) -> bool:
    """Remove a file, link or directory tree; False if some of it could not be removed."""
    def again(func, path, _exc):
        try:  # a read-only directory inside an earlier output: make it writable, try once more
            os.chmod(os.path.dirname(path), 0o700)
            func(path)
        except OSError:
            pass

    try:
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p, onerror=again)
        else:
            p.unlink(missing_ok=True)
    except OSError:
        return False
    return not os.path.lexists(p)


class _Lock:
    """An exclusive lock on ``.NAME.lock`` beside a target (flock: released if the holder dies)."""

    def __init__(self, target: Path, option: str):
        import fcntl

        self.path = _lock_path(target)
        flags = os.O_RDWR | os.O_CREAT | getattr(os, "O_CLOEXEC", 0) | getattr(os, "O_NOFOLLOW", 0)
        for _ in range(5):
            try:
                fd = os.open(self.path, flags, 0o644)
            except OSError as exc:
                if exc.errno in (errno.ELOOP, errno.EISDIR, errno.ENXIO):  # not a file we would have made
                    raise OutputError(f"{_where(option, target)}: its lock file {self.path} is not a regular file; "
                                      f"remove it") from None
                raise
            if not stat.S_ISREG(os.fstat(fd).st_mode):
                os.close(fd)
                raise OutputError(f"{_where(option, target)}: its lock file {self.path} is not a regular file; "
                                  f"remove it")
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as exc:
                holder = ""
                try:
                    holder = os.pread(fd, 32, 0).decode("ascii", "replace").strip()
                except OSError:  # pragma: no cover
                    pass
                os.close(fd)
                if exc.errno in (errno.EAGAIN, errno.EACCES):
                    who = f" (pid {holder})" if holder.isdigit() else ""
                    raise OutputError(f"{_where(option, target)}: another escooter process{who} is writing it; wait "
                                      f"for it to finish or choose another {option or 'name'}") from None
                raise
            try:  # the file may have been removed by its previous holder between open and flock
                same = os.fstat(fd).st_ino == os.stat(self.path).st_ino
            except FileNotFoundError:
                same = False
            if same:
                os.ftruncate(fd, 0)
                os.pwrite(fd, str(os.getpid()).encode(), 0)
                self.fd = fd
                return
            os.close(fd)
        raise OutputError(f"{_where(option, target)}: cannot lock it (its lock file keeps changing)")  # pragma: no cover

    def release(self) -> None:
        if self.fd is None:
            return
        try:
            os.unlink(self.path)  # while still holding it (see the check in __init__)
        except OSError:
            pass
        os.close(self.fd)
        self.fd = None


_SIBLING = re.compile(r"\.(tmp|old)-(\d+)-(\d+)$")


def _stale_siblings(target: Path) -> list[str]:
    """Remove temporary siblings of target left by killed runs; words on what was found."""
    stem = _stem(target) + "."
    notes = []
    try:
        names = [e.name for e in os.scandir(target.parent if str(target.parent) else ".")]
    except OSError:
        return notes
    for name in sorted(names):
        if not name.startswith(stem):
            continue
        m = _SIBLING.fullmatch(name[len(stem) - 1:])
        if not m:
            continue
        tag, pid = m.group(1), int(m.group(2))
        p = target.with_name(name)
        if _pid_alive(pid):
            notes.append(f"{p} belongs to process {pid}, which is still running; left it alone")
        elif tag == "tmp":
            if _remove(p):
                notes.append(f"removed {p}, left half-written by an earlier run that was stopped")
            else:
                notes.append(f"could not remove {p}, left half-written by an earlier run that was stopped; "
                             f"remove it yourself")
        else:
            notes.append(f"{p} holds an earlier output that an interrupted run moved aside; kept it: rename it "
                         f"back or remove it")
    return notes


# ============================================================================ staging


def _os_error(option: str, path: Path, exc: OSError, doing: str) -> OutputError:
    return OutputError(f"{_where(option, path)}: cannot {doing} ({_reason(exc)}); nothing was written")


class Staging:
    """Targets written into temporary siblings, then renamed into place together.

    Use as a context manager: an exception inside aborts (temporaries removed, earlier
    outputs untouched, any ``OSError`` turned into one line); leaving without
    :meth:`commit` aborts too.

    Parameters
    ----------
    option : the option that named the targets, for messages
    targets : (path, kind) pairs, kind ``"dir"`` or ``"file"``, renamed in this order;
        messages name the last one (the one the user named)
    force : existing targets may be replaced
    replaceable : see :func:`check_path`
    """

    def __init__(self, option: str, targets: list[tuple[Path, str]], force: bool,
                 replaceable: Callable[[Path], str | None] | None = None):
        self.option = option
        self.targets = [check_path(p, option, kind, force, replaceable) for p, kind in targets]
        self.notes: list[str] = []
        self._locks: list[_Lock] = []
        self._made: list[Path] = []   # parent directories this staging created
        self.committed = False
        try:
            for t in self.targets:
                self._make_parents(t.final)
            for t in self.targets:
                try:
                    self._locks.append(_Lock(t.final, option))
                except OSError as exc:
                    raise _os_error(option, t.final, exc, f"create files in {t.final.parent}") from None
            for t in self.targets:
                self.notes += _stale_siblings(t.final)
            for t in self.targets:
                t.tmp = temp_sibling(t.final, "tmp")
                if t.kind == "dir":
                    try:
                        t.tmp.mkdir()
                    except OSError as exc:
                        raise _os_error(option, t.final, exc, "create a temporary directory beside it") from None
        except BaseException:
            self.abort()
            raise

    def _make_parents(self, final: Path) -> None:
        todo = [a for a in final.parents if not os.path.lexists(a)]
        for d in reversed(todo):
            try:
                d.mkdir()
            except FileExistsError:
                continue
            except OSError as exc:
                raise _os_error(self.option, final, exc, f"create the directory {d}") from None
            self._made.append(d)

    def tmp(self, final: Path) -> Path:
        """The temporary sibling to write ``final`` into."""
        for t in self.targets:
            if t.final == Path(final):
                return t.tmp
        raise KeyError(final)

    @contextmanager
    def writing(self) -> Iterator[None]:
        """A block that writes into the temporaries: an ``OSError`` in it (a full disk) is one line."""
        try:
            yield
        except OSError as exc:
            raise _os_error(self.option, self.targets[-1].final, exc, "write it") from None

    def commit(self) -> None:
        """Rename every temporary into place (see the module docstring); then release.

        A Ctrl-C during the renames is held until they are done (and then raised: the
        output is whole, and :data:`written` says so).
        """
        placed: list[tuple[Target, Path | None]] = []
        try:
            with interrupt.deferred("writing the output"):
                try:
                    for t in self.targets:
                        placed.append((t, self._place(t)))
                except BaseException:
                    for t, old in reversed(placed):  # put the earlier outputs back
                        _remove(t.final)
                        if old is not None:
                            try:
                                os.replace(old, t.final)
                            except OSError:  # pragma: no cover - named below
                                self.notes.append(f"could not put {old} back to {t.final}; rename it yourself")
                    raise
                self.committed = True
                written.extend(t.final for t in self.targets)
                for _, old in placed:
                    if old is not None and not _remove(old):
                        self.notes.append(f"could not remove {old}, the earlier output; remove it yourself")
                self._release()
        except OSError as exc:
            if self.committed:
                raise
            self.abort()
            raise _os_error(self.option, self.targets[-1].final, exc, "write it") from None
        except BaseException:
            self.abort()
            raise

    def _place(self, t: Target) -> Path | None:
        where = _where(self.option, t.final)
        appeared = OutputError(f"{where}: was created by something else while this run was writing; left it as "
                               f"it is, nothing was written")
        if t.before is not None:
            old = temp_sibling(t.final, "old")
            try:
                os.rename(t.final, old)
            except FileNotFoundError:  # removed meanwhile: nothing to keep
                old = None
            if old is not None:
                now = _snapshot(old)
                if now != t.before:
                    os.rename(old, t.final)
                    raise OutputError(f"{where}: changed while this run was writing ({_difference(t.before, now)}); "
                                      f"left it as it is, nothing was written")
                try:
                    os.replace(t.tmp, t.final)
                except BaseException:
                    os.rename(old, t.final)
                    raise
                return old
        if t.kind == "dir":
            try:
                os.rename(t.tmp, t.final)  # onto nothing or an empty directory only
            except OSError as exc:
                if exc.errno in (errno.ENOTEMPTY, errno.EEXIST, errno.ENOTDIR, errno.EISDIR):
                    raise appeared from None
                raise
            return None
        try:
            os.link(t.tmp, t.final)  # fails if anything is there now
        except FileExistsError:
            raise appeared from None
        except OSError as exc:
            if exc.errno not in (errno.EPERM, errno.EOPNOTSUPP, errno.ENOTSUP, errno.EMLINK, errno.ENOSYS,
                                 errno.EXDEV):
                raise
            if os.path.lexists(t.final):  # a file system without hard links: check, then rename
                raise appeared from None
            os.replace(t.tmp, t.final)
            return None
        os.unlink(t.tmp)
        return None

    def abort(self) -> None:
        """Remove the temporaries (and directories this staging created); release the locks."""
        if self.committed:
            return
        for t in self.targets:
            if t.tmp is not None and os.path.lexists(t.tmp):
                _remove(t.tmp)
        self._release()
        for d in reversed(self._made):
            try:
                d.rmdir()
            except OSError:
                break
        self._made = []

    def _release(self) -> None:
        for lock in self._locks:
            lock.release()
        self._locks = []

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            if not self.committed:
                self.abort()
            return False
        if isinstance(exc, KeyboardInterrupt):
            interrupt.acknowledge()
        self.abort()
        return False


class OutputDir(Staging):
    """A study's output directory being written; files go to a temporary sibling until
    :meth:`commit`."""

    def __init__(self, final: str | Path, force: bool = False, option: str = "--out"):
        super().__init__(option, [(Path(final), "dir")], force)
        self.final = self.targets[0].final
        self.files: list[str] = []

    @property
    def tmp(self) -> Path:  # type: ignore[override]
        """The temporary directory the files go to."""
        return self.targets[0].tmp

    tmp_dir = tmp

    def path(self, name: str) -> Path:
        self.files.append(name)
        return self.tmp_dir / name

    def write_text(self, name: str, text: str) -> None:
        with self.writing():
            self.path(name).write_text(text, encoding="utf-8")

    def write_csv(self, name: str, frame) -> None:
        with self.writing():
            with open(self.path(name), "w", encoding="utf-8", newline="") as fh:
                write_csv(fh, frame)

    def commit(self, manifest: dict[str, Any]) -> None:  # type: ignore[override]
        manifest = dict(manifest)
        manifest["files"] = sorted(set(self.files))
        with self.writing():
            (self.tmp_dir / MANIFEST).write_text(json.dumps(manifest, indent=2, default=str) + "\n",
                                                 encoding="utf-8")
        super().commit()



#: how every table's numbers are written: 10 significant digits
FLOAT_FORMAT = "%.10g"
#: rows of a table turned into text at a time
CSV_ROWS = 4_096


def _quoted(field: str) -> str:
    """A text field as the csv module writes it (minimal quoting, ``"`` doubled)."""
    if "," in field or '"' in field or "\n" in field or "\r" in field:
        return '"' + field.replace('"', '""') + '"'
    return field


def _csv_fields(column) -> list[str]:
    """The fields of one column's values in a CSV, as ``pandas.DataFrame.to_csv`` writes
    them with :data:`FLOAT_FORMAT`, quoted where needed: a float64 column formatted here, a
    value at a time without pandas' per-value checks (the bulk of a large table's cost),
    nan as an empty field; an int64 or bool column as ``str``; any other column (text,
    nullable flags and counts) rendered by pandas itself and read back."""
    import csv
    import io

    import numpy as np

    dtype = column.dtype
    if dtype == np.float64:
        x = column.to_numpy()
        fields = list(map(FLOAT_FORMAT.__mod__, x.tolist()))
        nan = np.isnan(x)
        if nan.any():
            for i in np.flatnonzero(nan).tolist():
                fields[i] = ""
        return fields
    if dtype == np.int64 or dtype == np.bool_:
        return list(map(str, column.to_numpy().tolist()))
    text = column.to_frame().to_csv(index=False, header=False, float_format=FLOAT_FORMAT, lineterminator="\n")
    return [_quoted(row[0]) if row else "" for row in csv.reader(io.StringIO(text, newline=""))]


def write_csv(fh, frame, header: bool = True) -> None:
    """A table into the open text file ``fh`` (opened with ``newline=""``): the same text
    as ``frame.to_csv(fh, index=False, header=header, float_format=FLOAT_FORMAT)`` (the
    tests compare them) in less than half its time for a table of numbers: each column is
    turned into its fields once (:func:`_csv_fields`), and the rows are joined."""
    import csv

    if frame.shape[1] <= 1:   # one column: the csv module's rules for an empty row (pandas' own writer)
        frame.to_csv(fh, index=False, header=header, float_format=FLOAT_FORMAT)
        return
    if header:
        csv.writer(fh, lineterminator=os.linesep).writerow([str(c) for c in frame.columns])
    if len(frame) == 0:
        return
    for a in range(0, len(frame), CSV_ROWS):   # a block of rows at a time: its text, not the table's
        block = frame.iloc[a:a + CSV_ROWS]
        columns = [_csv_fields(block.iloc[:, i]) for i in range(block.shape[1])]
        fh.write(os.linesep.join(map(",".join, zip(*columns))))
        fh.write(os.linesep)
        del columns


@contextmanager
def output_dir(out: str | Path, force: bool) -> Iterator[OutputDir]:
    """Context manager: yields an :class:`OutputDir`; aborts (removes the temporary) on error."""
    with OutputDir(out, force) as od:
        yield od


def write_file(path: str | Path, data: str | bytes, option: str = "--out", force: bool = False) -> list[str]:
    """Write one file whole (temporary sibling, then rename); return notes (stale temporaries)."""
    target = Path(path)
    with Staging(option, [(target, "file")], force) as st:
        with st.writing():
            tmp = st.tmp(target)
            if isinstance(data, str):
                tmp.write_text(data, encoding="utf-8")
            else:
                tmp.write_bytes(data)
        st.commit()
        return st.notes


#: The command line of the running command, set by the command line on entry (None: sys.argv).
COMMAND_LINE: list[str] | None = None


def base_manifest(kind: str, scenario_path: str | Path | None, started: float, **extra: Any) -> dict[str, Any]:
    m: dict[str, Any] = {
        "tool": TOOL,
        "format_version": FORMAT_VERSION,
        "kind": kind,
        "tool_version": __version__,
        "command": " ".join(COMMAND_LINE if COMMAND_LINE is not None else [Path(sys.argv[0]).name] + sys.argv[1:]),
        "created_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "wall_time_s": round(time.perf_counter() - started, 3),
        "versions": library_versions(),
        "platform": platform.platform(),
    }
    if scenario_path is not None:
        m["scenario_file"] = str(scenario_path)
        try:
            m["scenario_sha256"] = sha256_file(scenario_path)
        except OSError:
            pass
    m.update(extra)
    return m


def library_versions() -> dict[str, str]:
    import importlib.metadata as md

    out = {"python": platform.python_version()}
    for name in ("numpy", "scipy", "pandas", "matplotlib", "numba", "pydantic", "typer", "pyyaml"):
        try:
            out[name] = md.version(name)
        except md.PackageNotFoundError:
            pass
    return out


# -- the files of a study's directory ---------------------------------------------------------

#: the tables a study's directory holds, by the part of the study that writes them, each in
#: the order of the frames its writer is given
TABLES: dict[str, tuple[str, ...]] = {
    "simulation": ("timeseries.csv", "summary.csv", "bounds.csv", "warnings.csv"),
    "montecarlo": ("runs.csv", "mc_summary.csv", "sensitivity.csv"),
    "rare": ("rare_events.csv", "rare_levels.csv"),
    "sweep": ("sweep.csv", "recommended.csv"),
    "sizing": ("sizing.csv",),
    "tune": ("tune.csv", "certificate.csv"),
    "stability": ("eigenvalues.csv", "stability_summary.csv"),
    "recover": ("recover.csv", "recover_summary.csv"),
}
#: the notes (one per line) a study's directory holds, by the kind of study
NOTES: dict[str, str] = {"montecarlo": "mc_notes.txt", "sweep": "sweep_notes.txt", "tune": "tune_notes.txt",
                         "recover": "recover_notes.txt"}
#: the scenario as it was run, every default filled in
RESOLVED = "scenario.resolved.yaml"
#: a tuning's chosen scenario (its gains set), to run as it is
CHOSEN = "chosen.yaml"


def _write_tables(od: OutputDir, part: str, frames) -> None:
    for name, frame in zip(TABLES[part], frames, strict=True):
        od.write_csv(name, frame)


def write_simulation(od: OutputDir, result, formats: list[str], timeseries=None, figures: bool = True,
                     with_timeseries: bool = True) -> None:
    """The deterministic tables, the resolved scenario and (``figures``) the figures of a
    :class:`~escooter_cli.simulation.SimulationResult` (``timeseries``: a Monte Carlo
    study's, in place of the nominal run's; ``with_timeseries=False``: not written here)."""
    from .scenario import dump_scenario

    names, frames = TABLES["simulation"], (result.timeseries if timeseries is None else timeseries, result.summary,
                                           result.bounds, result.warnings)
    for name, frame in list(zip(names, frames, strict=True))[0 if with_timeseries else 1:]:
        od.write_csv(name, frame)
    od.write_text(RESOLVED, dump_scenario(result.scenario))
    if figures:
        from . import plots

        plots.simulation_figures(result, od.tmp, formats, od.path)


#: a Monte Carlo study's figures, in the order they are written (made by
#: :func:`escooter_cli.plots.montecarlo_figure_list`; a figure with nothing to draw is not written)
MONTECARLO_FIGURES = ("wheel_speed", "torque_speed", "inputs", "roll", "roll_rate", "torque", "mc_envelope",
                      "mc_max_roll_ecdf", "mc_measured_vs_bound", "mc_convergence", "mc_sensitivity", "mc_sobol",
                      "mc_torque_speed")
#: the study's results for the worker processes that write its figures and larger tables:
#: a file per part (``.outputs.<part>.pickle``) of its temporary directory, removed before the commit
JOB_DATA = ".outputs"


def drawn_by_workers(rows: int, streamed: bool) -> bool:
    """Whether a study of ``rows`` per-run rows, held in memory or ``streamed``, has its
    figures drawn by its local workers when it has several (:func:`workers_draw`)."""
    from .store import STREAM_ROWS

    return not streamed or rows <= STREAM_ROWS


def workers_draw(executor, rows: int, streamed: bool) -> bool:
    """Whether the local worker processes write a study's figures and larger tables: several
    of them, for a study held in memory or a streamed one of up to
    :data:`escooter_cli.store.STREAM_ROWS` rows (``--format parquet``: its dataset travels
    as its path and footers, each worker reading the columns its figure draws). A larger
    streamed study draws its figures in this process, after the workers have stopped, one
    figure's columns at a time: two workers drawing beside the passes over a million runs
    took its peak memory from about 570 to 800-900 MiB (measured)."""
    return getattr(executor, "name", "") == "processes" and getattr(executor, "workers", 1) > 1 and \
        drawn_by_workers(rows, streamed)


def in_workers(executor, mc) -> bool:
    """:func:`workers_draw` for a study's result."""
    from .store import RunTable

    return workers_draw(executor, len(mc.runs), isinstance(mc.runs, RunTable))


class _JobData:
    """A study's figure data (:func:`figure_data`) read back part by part, each part from its
    file when a job first asks for it, so that a worker holds what its job reads (a
    figure of the runs, not the time series as well)."""

    def __init__(self, stem: str):
        self._stem = stem

    def __getattr__(self, part: str):
        import pickle

        if part.startswith("_"):
            raise AttributeError(part)
        with open(f"{self._stem}.{part}.pickle", "rb") as fh:
            value = pickle.load(fh)
        setattr(self, part, value)
        return value


def output_job(job) -> list[str]:
    """One output of a Monte Carlo study, written by a local worker process into the
    study's temporary directory: ``("figure", data, stem, formats, directory)`` a figure of
    :data:`MONTECARLO_FIGURES`, ``("csv", data, (part, file name), None, directory)`` a
    table of the result. ``data``: where the parts of :func:`figure_data` were pickled
    (:data:`JOB_DATA`), each read when the job needs it. Returns the names of the files
    written."""
    kind, data, what, formats, directory = job
    mc = _JobData(data)
    directory = Path(directory)
    if kind == "csv":
        part, name = what
        with open(directory / name, "w", encoding="utf-8", newline="") as fh:
            write_csv(fh, getattr(mc, part))
        return [name]
    from . import plots

    return plots.render([(what, dict(plots.montecarlo_figure_list(mc))[what])], directory, formats)


#: the parts of :func:`figure_data` that each figure of :data:`MONTECARLO_FIGURES` reads
#: (every one reads ``nominal``: the figure list starts with the nominal run's)
FIGURE_PARTS = {
    "wheel_speed": ("nominal",), "torque_speed": ("nominal",), "inputs": ("nominal",), "roll": ("nominal",),
    "roll_rate": ("nominal",), "torque": ("nominal",),
    "mc_envelope": ("nominal", "scenario", "design", "timeseries"),
    "mc_max_roll_ecdf": ("nominal", "scenario", "design", "runs"),
    "mc_measured_vs_bound": ("nominal", "scenario", "design", "runs"),
    "mc_convergence": ("nominal", "scenario", "runs"),
    "mc_sensitivity": ("nominal", "scenario", "design", "sensitivity"),
    "mc_sobol": ("nominal", "scenario", "design", "sensitivity"),
    "mc_torque_speed": ("nominal", "scenario", "timeseries"),
}


def figure_data(mc) -> dict:
    """What a Monte Carlo study's figures and its larger tables read of its result
    (:func:`escooter_cli.plots.montecarlo_figure_list`), by attribute, in plain containers: pickled for
    the workers, it needs the scenario's module and pandas' to be read back, not the
    engine's and the study's (the workers' fork server has them in already). ``mc``: the
    result, or what there is of it so far (the parts it does not have are left out)."""
    from types import SimpleNamespace

    out = {}
    n = getattr(mc, "nominal", None)
    if n is not None:
        out["nominal"] = SimpleNamespace(scenario=n.scenario, timeseries=n.timeseries, summary=n.summary,
                                         bounds=n.bounds, path_xy=n.path_xy, trajectories=n.trajectories)
    d = getattr(mc, "design", None)
    if d is not None:
        sal = d.saltelli
        out["design"] = SimpleNamespace(runs=d.runs,
                                        saltelli=None if sal is None else SimpleNamespace(base_runs=sal.base_runs))
    for part in ("scenario", "runs", "timeseries", "summary", "sensitivity"):
        if getattr(mc, part, None) is not None:
            out[part] = getattr(mc, part)
    return out


def _write_parts(data: Path, parts: dict) -> None:
    import pickle

    for part, value in parts.items():
        with open(f"{data}.{part}.pickle", "wb") as fh:
            pickle.dump(value, fh, protocol=pickle.HIGHEST_PROTOCOL)


class EarlyFigures:
    """The figures of a Monte Carlo study that its local workers draw as soon as what they
    read exists, while this process goes on with the study's tables: called with what
    there is of the result once the runs are done (the nominal run; a streamed study's
    dataset too), it starts the figures of :data:`FIGURE_PARTS` that need nothing more
    (:meth:`escooter_cli.executor.ProcessExecutor.start`); :func:`write_montecarlo` waits
    for them and draws the rest. The same files as drawn afterwards (the same data)."""

    def __init__(self, od: OutputDir, formats: list[str], executor):
        self.od = od
        self.formats = tuple(formats)
        self.executor = executor
        self.stems: list[str] = []
        self.parts: set[str] = set()
        self._pending = None

    def __call__(self, partial) -> None:
        data = self.od.tmp / JOB_DATA
        parts = figure_data(partial)
        stems = [s for s in MONTECARLO_FIGURES if set(FIGURE_PARTS[s]) <= set(parts)]
        if not stems:
            return
        parts = {k: v for k, v in parts.items() if any(k in FIGURE_PARTS[s] for s in stems)}
        with self.od.writing():
            _write_parts(data, parts)
        self.parts |= set(parts)
        self.stems = stems
        self._pending = self.executor.start(output_job, [("figure", str(data), stem, self.formats, str(self.od.tmp))
                                                         for stem in stems])

    def finish(self) -> list[str]:
        """Wait for the figures; the names of the files written."""
        if self._pending is None:
            return []
        names = [name for names in self._pending.result() for name in names]
        self._pending = None
        return names

    def cancel(self) -> None:
        if self._pending is not None:
            self._pending.cancel()
            self._pending = None


def early_figures(od: OutputDir, formats: list[str], executor, scenario, rows: int,
                  streamed: bool) -> EarlyFigures | None:
    """An :class:`EarlyFigures` for a study of ``rows`` per-run rows whose figures its local
    workers draw (:func:`workers_draw`), or None: a study with rare events runs them on the
    same workers after the Monte Carlo runs."""
    if not workers_draw(executor, rows, streamed) or scenario.uncertainty is None or \
            scenario.uncertainty.rare_events is not None:
        return None
    return EarlyFigures(od, formats, executor)


def _write_in_workers(od: OutputDir, mc, formats: list[str], executor, runs_csv: bool,
                      early: EarlyFigures | None = None) -> None:
    """timeseries.csv, (``runs_csv``) runs.csv and the figures of a Monte Carlo study,
    written by the study's worker processes side by side (the longest first), each reading
    the parts of the result it needs from their files; ``early``: the figures already
    started, waited for first."""
    data = od.tmp / JOB_DATA
    parts = figure_data(mc)
    done = early.stems if early is not None else []
    with od.writing():
        try:
            _write_parts(data, {k: v for k, v in parts.items() if early is None or k not in early.parts})
            jobs = [("csv", str(data), ("runs", TABLES["montecarlo"][0]), None, str(od.tmp))] if runs_csv else []
            jobs.append(("csv", str(data), ("timeseries", TABLES["simulation"][0]), None, str(od.tmp)))
            jobs += [("figure", str(data), stem, tuple(formats), str(od.tmp)) for stem in MONTECARLO_FIGURES
                     if stem not in done]
            names = early.finish() if early is not None else []
            names += [name for names_ in executor.map(output_job, jobs) for name in names_]
            for name in names:
                od.path(name)
        finally:
            if early is not None:
                early.cancel()
            for part in set(parts) | (early.parts if early is not None else set()):
                Path(f"{data}.{part}.pickle").unlink(missing_ok=True)


def write_montecarlo(od: OutputDir, mc, rare, formats: list[str], runs_format: str | None = None,
                     executor=None, early: EarlyFigures | None = None) -> str:
    """A Monte Carlo study: its nominal run's tables, the runs (runs.csv or the Parquet
    dataset runs/, ``runs_format`` csv, parquet or None: by size; see
    :func:`escooter_cli.store.write_runs`), summary, sensitivity and notes, the figures, and
    (``rare`` not None) the rare-event tables and figures. Returns what holds the runs.

    ``executor``: the study's; several local worker processes write the figures and the
    larger tables side by side (:func:`in_workers`), the same files as this process writes;
    ``early``: the figures they began after the runs (:class:`EarlyFigures`)."""
    from . import store

    parallel = in_workers(executor, mc)
    write_simulation(od, mc.nominal, formats, timeseries=mc.timeseries, figures=False, with_timeseries=not parallel)
    runs_name, summary_name, sensitivity_name = TABLES["montecarlo"]
    od.write_csv(summary_name, mc.summary)
    od.write_csv(sensitivity_name, mc.sensitivity)
    od.write_text(NOTES["montecarlo"], "\n".join(mc.notes) + "\n")
    # a streamed study's runs.csv is written from its dataset here, after the figures
    runs_csv = parallel and not isinstance(mc.runs, store.RunTable) and \
        store.output_format(runs_format, len(mc.runs)) == "csv"
    if parallel:
        _write_in_workers(od, mc, formats, executor, runs_csv, early)
    else:
        if early is not None:   # (not started: early_figures asks for the same workers)
            early.cancel()
        from . import plots

        plots.montecarlo_figures(mc, od.tmp, formats, od.path)
    # after the figures, which read a streamed dataset; a CSV written from it replaces it
    runs_written = runs_name if runs_csv else store.write_runs(od, mc.runs, runs_format)
    if rare is not None:
        from . import plots

        _write_tables(od, "rare", (rare.table, rare.levels))
        plots.rare_figures(rare, od.tmp, formats, od.path)
    return runs_written


def write_sweep(od: OutputDir, result, sizing, formats: list[str]) -> None:
    """A sweep: its table, recommendation, (``sizing`` not None) the sizing table, the
    resolved scenario, the notes and the figures."""
    from . import plots
    from .scenario import dump_scenario

    _write_tables(od, "sweep", (result.table, result.recommendation))
    if sizing is not None:
        _write_tables(od, "sizing", (sizing,))
    od.write_text(RESOLVED, dump_scenario(result.scenario))
    od.write_text(NOTES["sweep"], "\n".join(result.notes) + "\n")
    plots.sweep_figures(result, od.tmp, formats, od.path)


def write_stability(od: OutputDir, st, scenario, formats: list[str]) -> None:
    """The eigenvalues against speed of a whipple plant (``st``, from
    :func:`escooter_cli.plants.stability.analyse`), their summary, the scenario and the figures."""
    from .plants import stability as stab
    from .scenario import dump_scenario
    from .stability_plots import stability_figures

    _write_tables(od, "stability", (stab.table(st), stab.summary(st)))
    od.write_text(RESOLVED, dump_scenario(scenario))
    stability_figures(st, od.tmp, formats, od.path, title=scenario.title)


def write_recover(od: OutputDir, result, formats: list[str]) -> None:
    """The recoverable region of :func:`escooter_cli.recover.recoverable_region`: its boundary,
    summary, notes, the resolved scenario and the figures."""
    from . import plots
    from .scenario import dump_scenario

    _write_tables(od, "recover", (result.boundary, result.summary))
    od.write_text(NOTES["recover"], "\n".join(result.notes) + "\n")
    od.write_text(RESOLVED, dump_scenario(result.scenario))
    plots.recover_figures(result, od.tmp, formats, od.path)


def write_tune(od: OutputDir, result, formats: list[str]) -> None:
    """A tuning (:func:`escooter_cli.tune.tune`): its designs, certificates, the chosen scenario,
    the resolved scenario, the notes and the figures."""
    from .scenario import dump_scenario
    from .tune import chosen_yaml
    from .tune_plots import tune_figures

    _write_tables(od, "tune", (result.table, result.certificates))
    od.write_text(CHOSEN, chosen_yaml(result, dump_scenario))
    od.write_text(RESOLVED, dump_scenario(result.scenario))
    od.write_text(NOTES["tune"], "\n".join(result.notes) + "\n")
    tune_figures(result, od.tmp, formats, od.path)
