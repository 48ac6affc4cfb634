"""Writing outputs: whole or not at all, with the usual file mode, reproducible archives.

Every file the project writes goes through `atomic_output` (a temp file beside the target,
renamed into place on success) and every archive (FMU, SSP) through `write_zip`.
"""

from __future__ import annotations

import errno
import json
import math
import os
import shutil
import tempfile
import zipfile
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

from .errors import LpvFmuError

#: fixed timestamps in archives: identical inputs give byte-identical FMUs and SSPs
ZIP_DATE = (2024, 1, 1, 0, 0, 0)
#: regular file, rw-r--r-- (the file-type bits matter to unzip and some importers)
_ZIP_FILE_MODE = 0o100644


def _current_umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def default_file_mode() -> int:
    """0666 & ~umask, the mode `open()` would give (mkstemp alone gives 0600)."""
    return 0o666 & ~_current_umask()


@contextmanager
def atomic_output(path: str | Path, *, suffix: str = ".tmp") -> Iterator[Path]:
    """Yield a temp path in the target's folder; on success it replaces `path` (with the usual
    file mode), on any error it is removed (a failed write never leaves a partial file or
    clobbers the old one)."""
    path = Path(path)
    created = _missing_folders(path.parent)
    try:
        if path.is_dir():
            raise LpvFmuError(f"{path}: is a folder, expected a file name")
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=suffix)
    except (OSError, FileExistsError) as exc:
        _remove_empty(created)
        raise LpvFmuError(f"{path}: cannot write into '{path.parent}' "
                          f"({getattr(exc, 'strerror', None) or exc})") from None
    os.close(fd)
    try:
        yield Path(tmp)
        os.chmod(tmp, default_file_mode())
        os.replace(tmp, path)
    except OSError as exc:
        # a full disk or a quota mid-write: named with the file and its folder, the old file kept
        _discard(tmp, created)
        raise LpvFmuError(f"{path}: cannot write into '{path.parent}' "
                          f"({exc.strerror or exc})") from None
    except BaseException:
        _discard(tmp, created)
        raise


def _discard(tmp: str, created) -> None:
    if os.path.exists(tmp):
        os.unlink(tmp)
    _remove_empty(created)


def write_zip(root: Path, target: Path) -> None:
    """Every file under `root` into the zip `target`: sorted, fixed dates, regular-file modes."""
    with zipfile.ZipFile(target, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for path in sorted(p for p in Path(root).rglob("*") if p.is_file()):
            info = zipfile.ZipInfo(path.relative_to(root).as_posix(), date_time=ZIP_DATE)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = _ZIP_FILE_MODE << 16
            info.create_system = 3      # unix: the mode bits above are meaningful
            zf.writestr(info, path.read_bytes())


def check_output_folder(out_dir: str | Path, what: str = "output folder") -> Path:
    """Fail early, writing nothing, if `out_dir` cannot become an output folder: an existing
    non-folder, a non-folder on the way to it, or a folder it would be created in that is not
    writable."""
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise LpvFmuError(f"{out_dir}: is a file, expected an {what}")
    existing = out_dir
    while not existing.exists():
        if existing.parent == existing:
            break
        existing = existing.parent
    if not existing.is_dir():
        raise LpvFmuError(f"{out_dir}: cannot create the {what}: '{existing}' is not a folder")
    problem = _write_problem(existing)
    if problem:
        raise LpvFmuError(f"{out_dir}: cannot write into '{existing}' ({problem})")
    return out_dir


#: what check_output_folder writes (and removes) to learn that a folder takes files: a full
#: disk fails here, before the work, rather than after a synthesis
WRITE_PROBE_BYTES = 1 << 20

_WRITE_ERRORS = {errno.ENOSPC: "no space left on device", errno.EROFS: "read-only file system",
                 errno.EACCES: "permission denied", errno.EPERM: "permission denied",
                 errno.EDQUOT: "disk quota exceeded"}


def _describe_os_error(exc: OSError) -> str:
    return _WRITE_ERRORS.get(exc.errno) or exc.strerror or str(exc)


def _write_problem(folder: Path) -> str | None:
    """Why files cannot be written into `folder` (None if they can): a probe file of
    WRITE_PROBE_BYTES, written, synced to the disk and removed."""
    try:
        fd, probe = tempfile.mkstemp(dir=folder, prefix=".lpvfmu-probe-")
    except OSError as exc:
        return _describe_os_error(exc)
    try:
        os.write(fd, b"\0" * WRITE_PROBE_BYTES)
        os.fsync(fd)
    except OSError as exc:
        return _describe_os_error(exc)
    finally:
        os.close(fd)
        os.unlink(probe)
    return None


def _missing_folders(folder: Path) -> list[Path]:
    """`folder` and its ancestors that do not exist yet, deepest first."""
    missing = []
    while not folder.exists() and folder.parent != folder:
        missing.append(folder)
        folder = folder.parent
    return missing


@contextmanager
def staged_folder(out_dir: str | Path) -> Iterator[Path]:
    """A staging folder inside `out_dir` for a set of outputs; on success every file in it is
    moved into `out_dir`, on any error (or Ctrl-C) the staging folder is removed and `out_dir`
    keeps what it had (a folder created for the set is removed again).

    The moves themselves are undone too if they are interrupted: a file about to be replaced
    is first linked into the staging folder and put back."""
    out_dir = Path(out_dir)
    check_output_folder(out_dir)
    created = _missing_folders(out_dir)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        staging = Path(tempfile.mkdtemp(dir=out_dir, prefix=".lpvfmu-staging-"))
    except OSError as exc:
        _remove_empty(created)
        raise LpvFmuError(f"{out_dir}: cannot write there ({_describe_os_error(exc)})") from None
    try:
        yield staging
        _move_all(staging, out_dir)
    except BaseException as exc:
        shutil.rmtree(staging, ignore_errors=True)
        _remove_empty(created)
        if isinstance(exc, OSError) and exc.errno in _WRITE_ERRORS:
            # a disk that filled up during the writes: name the folder (write() names no file)
            raise LpvFmuError(f"{out_dir}: writing the outputs failed ({_describe_os_error(exc)}); "
                              f"nothing was written") from None
        raise
    shutil.rmtree(staging, ignore_errors=True)


def _move_all(staging: Path, out_dir: Path) -> None:
    mode = default_file_mode()
    files = sorted(p for p in staging.rglob("*") if p.is_file())
    backups = Path(tempfile.mkdtemp(dir=staging, prefix=".replaced-"))
    done: list[tuple[Path, Path | None]] = []       # (target, backup of what it replaced)
    try:
        for i, path in enumerate(files):
            target = out_dir / path.relative_to(staging)
            target.parent.mkdir(parents=True, exist_ok=True)
            backup = None
            if target.is_file():
                backup = backups / str(i)
                try:
                    os.link(target, backup)
                except OSError:             # no hard links here (e.g. FAT): a copy
                    shutil.copy2(target, backup)
            os.chmod(path, mode)
            os.replace(path, target)
            done.append((target, backup))
    except BaseException:
        for target, backup in reversed(done):
            if backup is not None:
                os.replace(backup, target)
            else:
                target.unlink(missing_ok=True)
        raise


def _remove_empty(folders: list[Path]) -> None:
    for folder in folders:              # deepest first
        try:
            folder.rmdir()
        except OSError:
            return


def _json_default(o):
    import numpy as np
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serializable: {type(o).__name__}")


def _finite(o):
    if isinstance(o, float) and not math.isfinite(o):
        return None
    if isinstance(o, dict):
        return {k: _finite(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_finite(v) for v in o]
    return o


def write_json(path: str | Path, data) -> Path:
    """JSON written atomically; NaN and inf become null (strict JSON), numpy values plain."""
    with atomic_output(path) as tmp, open(tmp, "w") as fh:
        json.dump(_finite(data), fh, indent=1, default=_json_default)
        fh.write("\n")
    return Path(path)
