"""bench/code_version.py: the commit a result was written by, from a checkout or from a `git archive` of one."""
from __future__ import annotations

import importlib.util
import shutil
import subprocess
import tarfile
from pathlib import Path

import pytest

from tests._bench_helpers import bench_module

ROOT = Path(__file__).resolve().parents[1]


def _git(*args):
    return subprocess.run(["git", "-C", str(ROOT), *args], capture_output=True, text=True)


pytestmark = pytest.mark.skipif(shutil.which("git") is None or _git("rev-parse", "HEAD").returncode != 0,
                                reason="needs a git checkout")


def test_checkout_reports_its_head():
    version = bench_module("code_version").code_version()
    assert version["source"] == "git checkout"
    assert version["commit"] == _git("rev-parse", "HEAD").stdout.strip()
    assert isinstance(version["dirty"], bool)


def test_archive_carries_the_commit_it_was_made_from(tmp_path):
    if _git("cat-file", "-e", "HEAD:bench/code_version.py").returncode or \
            "export-subst" not in _git("show", "HEAD:.gitattributes").stdout:
        pytest.skip("HEAD does not hold bench/code_version.py with its export-subst attribute yet")
    archive = tmp_path / "head.tar"
    assert _git("archive", "-o", str(archive), "HEAD", "bench/code_version.py").returncode == 0
    with tarfile.open(archive) as tar:
        text = tar.extractfile("bench/code_version.py").read()
    archived = tmp_path / "bench" / "code_version.py"  # outside any checkout: no git to ask
    archived.parent.mkdir()
    archived.write_bytes(text)
    spec = importlib.util.spec_from_file_location("archived_code_version", archived)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    version = module.code_version()
    assert version == {"commit": _git("rev-parse", "HEAD").stdout.strip(), "dirty": False, "source": "git archive"}
