"""
The checks of a loaded checkpoint: the clear errors for a file that is not a complete checkpoint
(:func:`readable_checkpoint`) and for loaded parameters that are not finite (:func:`check_loaded_parameters`).
"""

import contextlib
import io
import os
import pickle
import zipfile
import zlib
from collections.abc import Iterator

import torch as th

from sb3_bdqn.bdqn.non_finite import NonFiniteError


#: What loading a truncated or corrupted checkpoint raises (besides a ``ValueError`` caused by ``BadZipFile``)
CORRUPT_CHECKPOINT_ERRORS = (zipfile.BadZipFile, EOFError, pickle.UnpicklingError, RuntimeError)


def check_checkpoint_archive(path: str | os.PathLike[str] | io.BufferedIOBase) -> None:
    """
    Check that a checkpoint is a complete zip archive holding SB3's ``data`` (every member's CRC is read), before SB3's
    ``load`` opens it: a file cut inside its last members or its central directory can otherwise look like the archive
    of an inner member and fail with an assertion (or, under ``python -O``, a ``TypeError``).

    :param path: The checkpoint: a path (``.zip`` added as SB3 does when the path itself does not exist) or a seekable
        file object (read, then put back where it was); anything else is left to SB3
    :raises ValueError: Saying that the checkpoint is truncated or corrupted
    """
    if isinstance(path, (str, os.PathLike)):
        file_path = os.fspath(path)
        if not os.path.exists(file_path) and os.path.exists(f"{file_path}.zip"):
            file_path = f"{file_path}.zip"
        if not os.path.isfile(file_path):
            return  # SB3's error for a missing file
        source: io.BufferedIOBase = open(file_path, "rb")  # closed below
        position = None
    elif hasattr(path, "seekable") and path.seekable():
        source, position = path, path.tell()
    else:
        return
    try:
        with zipfile.ZipFile(source) as archive:
            names = archive.namelist()
            bad = archive.testzip()
    except (zipfile.BadZipFile, zlib.error, EOFError, OSError) as error:
        raise ValueError(f"BDQN: cannot load {path!r}: not a complete zip file (truncated or corrupted: {error})") from error
    finally:
        if position is None:
            source.close()
        else:
            source.seek(position)
    if "data" not in names or bad is not None:
        problem = f"bad CRC in {bad}" if bad is not None else f"no 'data' among {sorted(names)[:5]}"
        raise ValueError(f"BDQN: cannot load {path!r}: the checkpoint is truncated or corrupted ({problem})")


def unreadable_checkpoint(path: str | os.PathLike[str] | io.BufferedIOBase, error: Exception) -> Exception:
    """
    The clear error for a checkpoint that SB3's ``load`` cannot read (the error itself if it is another one).

    :param path: The checkpoint
    :param error: What ``load`` raised: a ``ValueError`` or one of :data:`CORRUPT_CHECKPOINT_ERRORS`
    """
    if isinstance(error, ValueError) and not isinstance(error, CORRUPT_CHECKPOINT_ERRORS):
        if isinstance(error.__cause__, zipfile.BadZipFile):
            return ValueError(
                f"BDQN: cannot load {path!r}: not a complete zip file (truncated or corrupted: {error.__cause__})"
            )
        return error
    return ValueError(
        f"BDQN: cannot load {path!r}: the checkpoint is truncated or corrupted ({type(error).__name__}: {error})"
    )


@contextlib.contextmanager
def readable_checkpoint(path: str | os.PathLike[str] | io.BufferedIOBase) -> Iterator[None]:
    """
    Around SB3's ``load`` of a checkpoint: :func:`check_checkpoint_archive` first, then what loading a file that is
    not a complete checkpoint raises becomes the clear error of :func:`unreadable_checkpoint`.

    :param path: The checkpoint
    """
    check_checkpoint_archive(path)
    try:
        yield
    except (ValueError, *CORRUPT_CHECKPOINT_ERRORS) as error:
        clear = unreadable_checkpoint(path, error)
        if clear is error:
            raise
        raise clear from error


def check_loaded_parameters(policy: th.nn.Module) -> None:
    """:raises NonFiniteError: If a loaded parameter of the policy is NaN or inf."""
    bad = [name for name, param in policy.named_parameters() if not bool(th.isfinite(param).all())]
    if bad:
        raise NonFiniteError(
            f"BDQN: the loaded parameters {', '.join(bad)} hold non-finite values (NaN or inf): the checkpoint is "
            "corrupted (check_finite=False loads it anyway)"
        )
