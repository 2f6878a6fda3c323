"""The one rule for every file rig writes (sessions, reports, sweep and study outputs).

* An existing file is never opened for writing nor replaced unless the command's flag that
  named it came with ``--force``; a command's own input is never replaced, even with
  ``--force``. Inputs are compared by device and inode (``os.path.samefile``), not by name,
  so ``./S.mcap``, an absolute path or a hard link to the input are all the input.
* A file is written under a temporary name in its own directory (``.NAME.tmp-XXXXXXXX``,
  dot-prefixed so globs such as ``*.mcap`` never pick it up), flushed to disk and renamed
  to NAME only when complete: a reader sees the old file or the finished new one, never a
  part. Without ``--force`` the rename is a hard link plus unlink, which fails if NAME
  appeared meanwhile, so even a race cannot replace a file.
* A folder output (``rig report -o DIR``, ``rig study --out DIR``) onto an existing file is
  refused; onto a folder that holds an earlier output of the command it needs ``--force``.

Refusals are :class:`OutputRefused`: one line naming the path and the flag (the CLI prints
it and exits 2). Standard library only (and rig.startup's signal deferral), so the session
writer process imports it cheaply: that process renames a session's file itself, because it
outlives a killed rig.
"""
from __future__ import annotations

import contextlib
import errno
import os
import secrets
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Iterable, Iterator

from rig.startup import deferred_signals

TEMP_MARK = ".tmp-"


@dataclass(frozen=True)
class OutputTarget:
    """How a command's output files may be written: the flag that named them, whether --force came
    with it, and the command's inputs (never replaced)."""

    flag: str
    force: bool = False
    inputs: tuple[Path | str, ...] = ()


class OutputRefused(Exception):
    """An output the rule refuses; the message is one line naming the path and the flag."""

    code = 2


class OutputFailed(OutputRefused):
    """An output the system would not let be written (permissions, a full disk): one line, exit 1."""

    code = 1


def _failed(path: Path | str, exc: OSError) -> OutputFailed:
    return OutputFailed(f"{path}: cannot write ({exc.strerror or exc})")


def make_folder(folder: Path | str) -> None:
    """``folder`` and its parents, as needed (OutputFailed if the system refuses)."""
    try:
        Path(folder).mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise _failed(folder, exc) from None


def temp_path(path: Path | str) -> Path:
    """A fresh temporary name beside ``path``: same directory (so the rename is atomic), dot-prefixed."""
    p = Path(path)
    return p.with_name(f".{p.name}{TEMP_MARK}{secrets.token_hex(4)}")


def is_temp_name(name: str) -> bool:
    """Whether a file name is one :func:`temp_path` makes (what a check for leftovers looks for)."""
    return name.startswith(".") and TEMP_MARK in name


def _same_file(a: Path, b: Path) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


def check_not_input(path: Path | str, flag: str, inputs: Iterable[Path | str]) -> None:
    """Raise OutputRefused if ``path`` is (the same file as) one of ``inputs``."""
    for src in inputs:
        if _same_file(Path(path), Path(src)):
            raise OutputRefused(f"{path}: is this command's input; {flag} never replaces it (not even with --force)")


def check_file(path: Path | str, flag: str, force: bool = False, inputs: Iterable[Path | str] = ()) -> None:
    """Raise OutputRefused if the rule forbids writing ``path``: it is one of ``inputs`` (even with
    ``force``), a directory, or an existing file without ``force``."""
    p = Path(path)
    check_not_input(p, flag, inputs)
    if p.is_dir():
        raise OutputRefused(f"{p}: is a folder; {flag} needs a file name")
    if (p.exists() or p.is_symlink()) and not force:
        raise OutputRefused(f"{p}: exists; {flag} never replaces a file silently (--force replaces it)")


def check_folder(folder: Path | str, flag: str, names: Iterable[str], force: bool = False,
                 inputs: Iterable[Path | str] = ()) -> None:
    """Raise OutputRefused if ``folder`` cannot take a command's outputs ``names``: it is a file, or
    it holds one of them (an earlier output) without ``force``, or one of them is an input."""
    d = Path(folder)
    if d.exists() and not d.is_dir():
        raise OutputRefused(f"{d}: is a file; {flag} needs a folder")
    if not d.is_dir():
        return
    found = [n for n in names if (d / n).exists() or (d / n).is_symlink()]
    for n in found:
        check_file(d / n, flag, force=True, inputs=inputs)
    if found and not force:
        raise OutputRefused(f"{d}: holds an earlier output ({', '.join(found)}); {flag} replaces it only "
                            f"with --force")


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def publish(tmp: Path | str, path: Path | str, flag: str, force: bool = False) -> None:
    """Give the finished temporary file ``tmp`` its name ``path`` (same directory). Without
    ``force`` an existing ``path`` is never replaced (link, then unlink: EEXIST if it appeared
    meanwhile; OutputRefused then, and ``tmp`` is left for the caller to remove or keep)."""
    tmp, path = Path(tmp), Path(path)
    if force:
        os.replace(tmp, path)
    else:
        try:
            os.link(tmp, path)
        except FileExistsError:
            raise OutputRefused(f"{path}: appeared while it was being written; {flag} never replaces a file "
                                f"silently (--force replaces it)") from None
        except OSError:                     # no hard links here (some file systems): check, then rename
            if path.exists():
                raise OutputRefused(f"{path}: exists; {flag} never replaces a file silently "
                                    f"(--force replaces it)") from None
            os.rename(tmp, path)
        else:
            tmp.unlink()
    _fsync_dir(path.parent)


def publish_beside(tmp: Path | str, path: Path | str) -> Path:
    """Give ``tmp`` the first free name ``STEM.N.SUFFIX`` beside ``path`` (for a session whose
    name was taken while it ran: the run is kept, under another name); returns that name."""
    p = Path(path)
    for n in range(1, 10_000):
        alt = p.with_name(f"{p.stem}.{n}{p.suffix}")
        try:
            publish(tmp, alt, "--out")
        except OutputRefused:
            continue
        return alt
    raise OutputRefused(f"{path}: no free name beside it for the finished file {tmp}")


def create_temp(path: Path | str) -> tuple[IO[bytes], Path]:
    """A new temporary file beside ``path`` (its folder created if need be), open for writing."""
    p = Path(path)
    make_folder(p.parent)
    while True:
        tmp = temp_path(p)
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
        except FileExistsError:
            continue
        except OSError as exc:
            raise _failed(p, exc) from None
        return os.fdopen(fd, "wb"), tmp


def finish_temp(f: IO[bytes]) -> None:
    """Flush the temporary file to disk and close it (before :func:`publish`)."""
    try:
        f.flush()
        os.fsync(f.fileno())
    finally:
        f.close()


@contextlib.contextmanager
def write_file(path: Path | str, flag: str, force: bool = False,
               inputs: Iterable[Path | str] = ()) -> Iterator[IO[bytes]]:
    """Write ``path`` by the rule: checked first, written to a temporary file the body gets
    (binary), renamed when the body returns; if the body raises (Ctrl-C included), the temporary
    file is removed and ``path`` is as it was."""
    inputs = tuple(inputs)
    check_file(path, flag, force, inputs)
    tmp: Path | None = None
    try:
        with deferred_signals():        # a Ctrl-C now cannot leave a temporary file nobody removes
            f, tmp = create_temp(path)
        yield f
        try:
            finish_temp(f)
            check_not_input(path, flag, inputs)      # the input may have been linked there meanwhile
            with deferred_signals():
                publish(tmp, path, flag, force)
        except OSError as exc:
            raise _failed(path, exc) from None
    except BaseException:
        if tmp is not None:
            with deferred_signals():
                f.close()
                tmp.unlink(missing_ok=True)
        raise


def write_bytes(path: Path | str, data: bytes, flag: str, force: bool = False,
                inputs: Iterable[Path | str] = ()) -> None:
    with write_file(path, flag, force, inputs) as f:
        f.write(data)


def write_text(path: Path | str, text: str, flag: str, force: bool = False,
               inputs: Iterable[Path | str] = ()) -> None:
    write_bytes(path, text.encode("utf-8"), flag, force, inputs)


# -- folders swapped in whole (rig experiment) --

RENAME_EXCHANGE = 2
AT_FDCWD = -100


def _renameat2_exchange(a: Path, b: Path) -> bool:
    """Swap ``a`` and ``b`` atomically (Linux renameat2 RENAME_EXCHANGE); False where unavailable."""
    try:
        import ctypes
        libc = ctypes.CDLL(None, use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):
        return False
    fn.argtypes = (ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint)
    fn.restype = ctypes.c_int
    if fn(AT_FDCWD, os.fsencode(a), AT_FDCWD, os.fsencode(b), RENAME_EXCHANGE) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.ENOSYS, errno.EINVAL, errno.EOPNOTSUPP):
        return False                        # the kernel or the file system cannot exchange
    raise OSError(err, os.strerror(err), str(b))


def temp_folder(folder: Path | str) -> Path:
    """A new empty temporary folder beside ``folder`` (dot-prefixed, same parent: a rename swaps it in)."""
    d = Path(folder)
    d.parent.mkdir(parents=True, exist_ok=True)
    while True:
        tmp = temp_path(d)
        try:
            tmp.mkdir()
        except FileExistsError:
            continue
        return tmp


def swap_in_folder(tmp: Path | str, folder: Path | str) -> None:
    """Make the finished temporary folder ``tmp`` be ``folder``; the old ``folder``, if any, is
    deleted afterwards. Linux: one atomic exchange; elsewhere the old one is moved aside first."""
    import shutil
    tmp, folder = Path(tmp), Path(folder)
    if not folder.exists():
        os.rename(tmp, folder)
    elif _renameat2_exchange(tmp, folder):
        shutil.rmtree(tmp)                  # tmp now names the old folder
    else:
        aside = temp_path(folder)
        os.rename(folder, aside)
        try:
            os.rename(tmp, folder)
        except BaseException:
            os.rename(aside, folder)
            raise
        shutil.rmtree(aside)
    _fsync_dir(folder.parent)
