"""Writing results without destroying anything a user wrote.

Every file a command writes goes through here:

* :func:`check_outputs` runs before the work: each target's folder must exist, and a target that
  already exists is refused unless ``force`` is given (so minutes of computation never end in a
  crash on a bad path, and nothing is overwritten unasked);
* :func:`write_text` and :func:`save_figure` write to a temporary name beside the target and rename
  it into place, so an interrupted write leaves the previous file whole;
* :func:`replace_folder` swaps a fully written staging folder into place (the previous folder is
  moved aside first and removed only once the new one is there).
"""

from __future__ import annotations

import os
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path

__all__ = ["OutputError", "check_outputs", "write_text", "save_figure", "replace_folder",
           "staging_folder", "staged"]


class OutputError(ValueError):
    """An output path that cannot or may not be written: which, why, and the fix."""


def check_outputs(paths, force: bool = False, flag: str = "--force", folders: bool = False) -> None:
    """Refuse, before any work, targets whose folder is missing or that exist (unless ``force``).

    ``paths`` are files to be written (folders with ``folders=True``, whose missing parent
    folders are created); ``flag`` names the override in the message."""
    for p in paths:
        if p is None:
            continue
        p = Path(p)
        parent = p.parent if str(p.parent) else Path(".")
        if folders and not parent.exists():
            parent.mkdir(parents=True)  # models/piml-a: the folder of folders is made for you
        if not parent.is_dir():
            raise OutputError(f"{p}: the folder {parent} does not exist. Fix: create it "
                              f"(mkdir -p {parent}) or give another path.")
        if p.exists() and not force:
            kind = "folder" if p.is_dir() else "file"
            raise OutputError(f"{p}: the {kind} exists and would be overwritten. Fix: give "
                              f"another path, or add {flag} to replace it.")
        if p.exists() and p.is_dir() != folders:
            want, got = ("a folder", "a file") if folders else ("a file", "a folder")
            raise OutputError(f"{p}: is {got}, where {want} is to be written. Fix: give "
                              "another path.")


def _temp_beside(path: Path, suffix: str = "") -> Path:
    fd, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part" + suffix,
                                dir=path.parent if str(path.parent) else ".")
    os.close(fd)
    return Path(name)


def write_text(path, text: str) -> Path:
    """Write ``text`` to ``path`` atomically (temporary file beside it, then rename)."""
    path = Path(path)
    tmp = _temp_beside(path)
    try:
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def save_figure(fig, path, **kwargs) -> Path:
    """``fig.savefig(path)`` through a temporary file, so a failed save leaves the old figure."""
    path = Path(path)
    tmp = _temp_beside(path, path.suffix)
    try:
        fig.savefig(tmp, format=(path.suffix.lstrip(".") or "png"), **kwargs)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def staging_folder(final) -> Path:
    """A new empty folder beside ``final`` to write into before :func:`replace_folder`."""
    final = Path(final)
    parent = final.parent if str(final.parent) else Path(".")
    return Path(tempfile.mkdtemp(prefix=f".{final.name}.", suffix=".part", dir=parent))


def replace_folder(staging, final) -> Path:
    """Move the complete folder ``staging`` to ``final``. An existing ``final`` is renamed aside
    first and deleted only after the new one is in place; if anything fails, it is restored."""
    staging, final = Path(staging), Path(final)
    old = None
    if final.exists():
        old = Path(tempfile.mkdtemp(prefix=f".{final.name}.", suffix=".old",
                                    dir=final.parent if str(final.parent) else "."))
        old.rmdir()
        os.replace(final, old)
    try:
        os.replace(staging, final)
    except BaseException:
        if old is not None:
            os.replace(old, final)
        raise
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
    return final


@contextmanager
def staged(final):
    """``with staged(folder) as tmp:`` write everything into ``tmp`` (a new folder beside
    ``folder``); it replaces ``folder`` when the block ends, and is removed if the block fails."""
    final = Path(final)
    staging = staging_folder(final)
    try:
        yield staging
        replace_folder(staging, final)
    finally:
        if staging.exists():
            shutil.rmtree(staging, ignore_errors=True)
