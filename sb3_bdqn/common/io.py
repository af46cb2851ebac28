"""Files written so that a crash at any moment leaves either the previous file or the complete new one."""

import errno
import io
import os
import pathlib
import secrets
import shutil
import stat
import warnings
from collections.abc import Callable
from typing import Any

#: Any write permission bit (owner, group, others)
WRITE_BITS = stat.S_IWUSR | stat.S_IWGRP | stat.S_IWOTH


def _refused(path: pathlib.Path, why: str) -> PermissionError:
    """A ``PermissionError`` naming ``path`` (its ``filename``), as ``open(path, "wb")`` raises one."""
    return PermissionError(errno.EACCES, f"Permission denied ({why})", str(path))


def check_writable(target: pathlib.Path) -> None:
    """
    Refuse what writing ``target`` in place would refuse, before anything is written: an existing file without write
    permission, and a folder (the target's, or the nearest existing one above it where folders are missing) without
    write permission, where the file could not be created and the temporary file cannot be renamed. The permission
    bits are read explicitly besides ``os.access``: a file or folder without any write bit is refused also for root,
    whom the operating system lets write anything (a non-root owner would be refused).

    :param target: The file to write (a link already resolved)
    :raises PermissionError: Naming ``target``
    """
    try:
        mode = os.stat(target).st_mode
    except FileNotFoundError:
        mode = None
    if mode is not None and (not mode & WRITE_BITS or not os.access(target, os.W_OK)):
        raise _refused(target, f"the file is read-only, mode {oct(stat.S_IMODE(mode))}: it is not replaced")
    folder = target.parent
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    if not folder.is_dir():
        return  # a file where a folder should be: mkdir's own error
    folder_mode = os.stat(folder).st_mode
    if not folder_mode & WRITE_BITS or not os.access(folder, os.W_OK | os.X_OK):
        raise _refused(
            target,
            f"the folder {str(folder)!r} is not writable, mode {oct(stat.S_IMODE(folder_mode))}: a file in it cannot be "
            "created or replaced",
        )


def atomic_write(
    path: str | os.PathLike | io.BufferedIOBase, suffix: str, write: Callable[[Any], None]
) -> pathlib.Path | None:
    """
    Write a file so that a crash at any moment leaves either the previous file or the complete new one: ``write`` fills
    a temporary file next to the target, which is flushed to disk and renamed over the target (``os.replace``).
    Paths follow SB3's ``open_path`` rules: ``suffix`` is added to a path without one, and missing folders are created.
    As writing in place would: a symbolic link is written through (its target is replaced, the link stays), an
    existing file keeps its permission bits (a new one gets ``0o666`` minus the umask; the owner is not kept), and
    what writing in place would refuse is refused before anything is written (:func:`check_writable`: a read-only
    file, a read-only folder), with a ``PermissionError`` naming the target. Beyond writing in place, a writable file
    in a read-only folder is refused too (the temporary file cannot be created there).
    A file object is handed to ``write`` as it is.

    :param path: Where to write (a path), or a writable file object
    :param suffix: Suffix for a path without one (``"zip"``, ``"pkl"``)
    :param write: Writes the content into the file object it gets
    :return: The path written (a link's target), ``None`` for a file object
    :raises PermissionError: Naming the target, where it or its folder is not writable
    """
    if not isinstance(path, (str, os.PathLike)):
        write(path)
        return None
    target = pathlib.Path(path)
    if target.suffix == "" and suffix:
        target = pathlib.Path(f"{target}.{suffix}")
    if target.is_symlink():
        # write through the link (a dangling one creates its target, as open() would)
        target = pathlib.Path(os.path.realpath(target))
    if target.is_dir():
        warnings.warn(f"Path '{target}' is a folder. Will save instead to {target}_2")
        target = pathlib.Path(f"{target}_2")
    check_writable(target)
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
    except PermissionError as error:
        raise _refused(target, f"its folder cannot be created: {error}") from error
    try:
        mode: int | None = stat.S_IMODE(os.stat(target).st_mode)
    except FileNotFoundError:
        mode = None
    temporary = target.with_name(f".{target.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
    try:
        # O_EXCL: a fresh file; mode 0o666 minus the umask, as open() would give the target
        descriptor = os.open(temporary, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    except PermissionError as error:
        raise _refused(target, f"no file can be created in its folder: {error}") from error
    try:
        with os.fdopen(descriptor, "wb") as file:
            if mode is not None:
                os.fchmod(file.fileno(), mode)  # the existing file's permissions
            write(file)
            file.flush()
            os.fsync(file.fileno())
        os.replace(temporary, target)
    except BaseException as error:
        temporary.unlink(missing_ok=True)
        if isinstance(error, PermissionError) and error.filename == str(temporary):
            raise _refused(target, f"the temporary file could not replace it: {error}") from error
        raise
    try:  # make the rename itself durable (not possible on every platform)
        directory = os.open(target.parent, os.O_RDONLY)
    except OSError:
        return target
    try:
        os.fsync(directory)
    except OSError:
        pass
    finally:
        os.close(directory)
    return target


def atomic_copy(source: str | os.PathLike, destination: str | os.PathLike) -> pathlib.Path:
    """
    Copy a file with :func:`atomic_write` (``shutil.copyfile``'s content, written atomically and refused where
    writing in place would be).

    :param source: The file to copy
    :param destination: Where to write it (its suffix is kept as it is)
    :return: The path written
    """

    def copy(file: Any) -> None:
        with open(source, "rb") as original:
            shutil.copyfileobj(original, file)

    written = atomic_write(destination, "", copy)
    assert written is not None
    return written
