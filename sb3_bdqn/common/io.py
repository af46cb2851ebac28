"""Files written so that a crash at any moment leaves either the previous file or the complete new one."""

import io
import os
import pathlib
import secrets
import stat
import warnings
from collections.abc import Callable
from typing import Any


def atomic_write(
    path: str | os.PathLike | io.BufferedIOBase, suffix: str, write: Callable[[Any], None]
) -> pathlib.Path | None:
    """
    Write a file so that a crash at any moment leaves either the previous file or the complete new one: ``write`` fills
    a temporary file next to the target, which is flushed to disk and renamed over the target (``os.replace``).
    Paths follow SB3's ``open_path`` rules: ``suffix`` is added to a path without one, and missing folders are created.
    As writing in place would: a symbolic link is written through (its target is replaced, the link stays), and an
    existing file keeps its permission bits (a new one gets ``0o666`` minus the umask); the owner is not kept.
    A file object is handed to ``write`` as it is.

    :param path: Where to write (a path), or a writable file object
    :param suffix: Suffix for a path without one (``"zip"``, ``"pkl"``)
    :param write: Writes the content into the file object it gets
    :return: The path written (a link's target), ``None`` for a file object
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
    target.parent.mkdir(parents=True, exist_ok=True)
    try:
        mode: int | None = stat.S_IMODE(os.stat(target).st_mode)
    except FileNotFoundError:
        mode = None
    temporary = target.with_name(f".{target.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
    # O_EXCL: a fresh file; mode 0o666 minus the umask, as open() would give the target
    descriptor = os.open(temporary, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    try:
        with os.fdopen(descriptor, "wb") as file:
            if mode is not None:
                os.fchmod(file.fileno(), mode)  # the existing file's permissions
            write(file)
            file.flush()
            os.fsync(file.fileno())
        os.replace(temporary, target)
    except BaseException:
        temporary.unlink(missing_ok=True)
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
