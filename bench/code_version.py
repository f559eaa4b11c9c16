"""Which code wrote a result: the git commit of this checkout, or of the ``git archive`` it was unpacked from.

Long bench runs are started from an archive of a commit (so that editing the checkout cannot change a running job);
an archive has no ``.git``, so ``git archive`` writes the commit into :data:`ARCHIVE_COMMIT` itself (the
``export-subst`` attribute in ``.gitattributes``). In a checkout the placeholder stays and git is asked instead."""
from __future__ import annotations

import io
import subprocess
import tarfile
from pathlib import Path
from typing import Any, Dict, Optional

ARCHIVE_COMMIT = "$Format:%H$"  # replaced by the commit hash in a `git archive` of this file
ROOT = Path(__file__).resolve().parents[1]


def _git(*args: str) -> Optional[str]:
    try:
        done = subprocess.run(["git", "-C", str(ROOT), *args], capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.TimeoutExpired):
        return None
    return done.stdout.strip() if done.returncode == 0 else None


def code_version() -> Dict[str, Any]:
    """``{"commit", "dirty", "source"}``: an archive's commit (clean by construction), a checkout's HEAD and
    whether tracked files differ from it, or None for both where neither is known."""
    if not ARCHIVE_COMMIT.startswith("$Format"):
        return {"commit": ARCHIVE_COMMIT, "dirty": False, "source": "git archive"}
    commit = _git("rev-parse", "HEAD")
    if commit is None:
        return {"commit": None, "dirty": None, "source": "unknown"}
    status = _git("status", "--porcelain", "--untracked-files=no")
    return {"commit": commit, "dirty": None if status is None else bool(status), "source": "git checkout"}


def repository_commit(path: Path) -> Optional[str]:
    """HEAD of another repository (a checkout or a bare git directory), e.g. the navsim a cross-check ran; None if
    ``path`` is not one."""
    for args in (["--git-dir", str(path)], ["-C", str(path)]):
        try:
            done = subprocess.run(["git", *args, "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10)
        except (OSError, subprocess.TimeoutExpired):
            return None
        if done.returncode == 0:
            return done.stdout.strip()
    return None


def source_folder(path: Path, package: str, scratch: Path) -> Path:
    """A folder holding ``package`` of another repository: the checkout itself, or the package archived from a bare
    git directory into ``scratch/<package>_src``."""
    if (path / package / "__init__.py").exists():
        return path
    blob = subprocess.run(["git", "--git-dir", str(path), "archive", "HEAD", package], check=True,
                          capture_output=True).stdout
    target = scratch / f"{package}_src"
    target.mkdir(parents=True, exist_ok=True)
    tarfile.open(fileobj=io.BytesIO(blob)).extractall(target)
    return target
