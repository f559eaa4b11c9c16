"""Every relative link in the README and docs/ points to a file that exists and, with a #fragment, to a heading of
that file (GitHub's anchor rule), so moving a section cannot leave a dead link behind."""
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")


def github_anchor(heading: str) -> str:
    """GitHub's slug of a heading: lower case, punctuation other than '-' and '_' dropped, spaces to '-'."""
    text = heading.strip().lower()
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


def anchors(path: Path) -> set:
    seen, result, fenced = {}, set(), False
    for line in path.read_text(encoding="utf-8").splitlines():
        if line.startswith("```"):
            fenced = not fenced
        if fenced or not line.startswith("#"):
            continue
        slug = github_anchor(line.lstrip("#"))
        count = seen.get(slug, 0)
        seen[slug] = count + 1
        result.add(slug if count == 0 else f"{slug}-{count}")  # repeated headings get -1, -2, ...
    return result


def test_github_anchor_rule():
    assert github_anchor(" Candidate re-ranker (`pie_agent.candidate_scorer`; not in the paper)") == \
        "candidate-re-ranker-pie_agentcandidate_scorer-not-in-the-paper"
    assert github_anchor("A BEV frame: `bev_radius=64` (x, 2-core CPU)") == "a-bev-frame-bev_radius64-x-2-core-cpu"


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: p.name)
def test_relative_links_resolve(doc):
    dead = []
    for target in LINK.findall(doc.read_text(encoding="utf-8")):
        if re.match(r"[a-z]+:", target):  # http(s), mailto: not checked here
            continue
        file_part, _, fragment = target.partition("#")
        linked = doc if not file_part else (doc.parent / file_part).resolve()
        if not linked.exists():
            dead.append(f"{target}: no file {linked}")
        elif fragment and linked.suffix == ".md" and fragment not in anchors(linked):
            dead.append(f"{target}: no heading with anchor #{fragment} in {linked.name}")
    assert not dead, f"{doc.name}: " + "; ".join(dead)
