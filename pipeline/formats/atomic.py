"""Outputs that appear whole or not at all: write into a temporary beside the target, rename it into place.

Pure filesystem. `atomic_output(path)` yields a temporary path in the target's own folder (so the final rename
never crosses a file system): `.<stem>.tmp-<pid><suffix>` for a file (the suffix is kept, for writers that pick
their format by it), `.<name>.tmp-<pid>` for a folder, which is created empty. When the block ends normally the
temporary takes the target's place: os.replace for a file; for a folder, a rename, and when a folder is already
there it is first moved aside (`.<name>.old-<pid>`), the new one renamed in, and then the old one deleted. When
the block raises (any exception, KeyboardInterrupt included) the temporary is deleted and the target is left as
it was: absent stays absent, an existing file or folder is untouched.
"""
from __future__ import annotations

import os
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


def temporary_path(path: str | Path, folder: bool = False, tag: str = "tmp") -> Path:
    """The temporary beside `path`: `.<stem>.<tag>-<pid><suffix>` for a file, `.<name>.<tag>-<pid>` for a folder."""
    path = Path(path)
    if folder or not path.suffix:
        return path.with_name(f".{path.name}.{tag}-{os.getpid()}")
    return path.with_name(f".{path.stem}.{tag}-{os.getpid()}{path.suffix}")


def remove_path(path: Path) -> None:
    """Delete a file, link or folder tree at `path`; nothing when there is none."""
    if path.is_symlink() or path.is_file():
        path.unlink(missing_ok=True)
    elif path.is_dir():
        shutil.rmtree(path, ignore_errors=True)


def _make_parents(folder: Path) -> list[Path]:
    """Create `folder` and its missing parents; returns those created, outermost first."""
    missing = []
    while not folder.exists() and folder != folder.parent:
        missing.append(folder)
        folder = folder.parent
    made = []
    for d in reversed(missing):
        d.mkdir(exist_ok=True)
        made.append(d)
    return made


def _replace_folder(tmp: Path, path: Path) -> None:
    """Put the finished folder `tmp` at `path`; an existing `path` is moved aside first and deleted last."""
    if not (path.exists() or path.is_symlink()):
        os.rename(tmp, path)
        return
    if path.is_symlink() or not path.is_dir():
        raise NotADirectoryError(f"{path} is not a folder; cannot replace it with one")
    old = temporary_path(path, folder=True, tag="old")
    remove_path(old)
    os.rename(path, old)
    try:
        os.rename(tmp, path)
    except BaseException:
        os.rename(old, path)  # the target as it was
        raise
    remove_path(old)


@contextmanager
def atomic_output(path: str | Path, folder: bool = False) -> Iterator[Path]:
    """Yield a temporary path to write `path`'s content to; it replaces `path` when the block succeeds.

    folder=True: the temporary is an empty folder (missing parents of `path` are created, and removed again if
    the block fails). On any exception the temporary is deleted and `path` is left exactly as it was.
    """
    path = Path(path)
    made = _make_parents(path.parent)
    tmp = temporary_path(path, folder)
    try:
        remove_path(tmp)  # a leftover of an earlier process that had this pid
        if folder:
            tmp.mkdir()
        yield tmp
        if folder:
            _replace_folder(tmp, path)
        else:
            os.replace(tmp, path)
    except BaseException:
        remove_path(tmp)
        for d in reversed(made):  # innermost first; a folder something else wrote into stays
            try:
                d.rmdir()
            except OSError:
                break
        raise
