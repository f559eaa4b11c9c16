"""Append-only per-token results journal (JSON lines), so a killed scoring run resumes without losing or duplicating rows.

File ``<output_dir>/results_journal.jsonl``: line 1 is a header ``{"journal": ..., "format_version": 1, "run": {...}}``
describing the run (version, source, metric cache); every further line is one finished token row, written and
flushed (fsync) as soon as the row exists. On resume the header must match the new run, a torn last line
(the process died mid-write) is cut off, and tokens with a valid row are not scored again; tokens whose row is a
failure (``valid: false``, e.g. a missing metric cache) are scored again, and their new row is appended. A token
that appears twice keeps its last row.
"""
from __future__ import annotations

import json
import os
from typing import Any, Dict, List, Mapping, Optional

import numpy as np

JOURNAL_NAME = "results_journal.jsonl"
JOURNAL_KIND = "navsim_ext.evaluation.results_journal"
JOURNAL_VERSION = 1


class JournalMismatchError(ValueError):
    """The journal in the output folder belongs to a different run (other source, version or cache)."""


def _encode(row: Mapping[str, Any]) -> str:
    # Python's json writes NaN/Infinity and reads them back; floats use repr, so values round-trip exactly.
    return json.dumps(row, sort_keys=True, allow_nan=True, default=_to_builtin)


def _decode(line) -> Dict[str, Any]:
    row = json.loads(line)
    if row.get("simulated_states") is not None:  # (41, 11) as an array: ~8x less memory than nested lists
        row["simulated_states"] = np.asarray(row["simulated_states"], dtype=np.float64)
    return row


def _to_builtin(value: Any) -> Any:
    tolist = getattr(value, "tolist", None)  # numpy arrays and scalars
    if tolist is not None:
        return tolist()
    raise TypeError(f"journal rows hold JSON values, numpy arrays and scalars only; got {type(value).__name__}")


class ResultsJournal:
    """One JSONL journal. ``rows`` holds the rows already finished (from a previous run when resuming)."""

    def __init__(self, path: str, run: Mapping[str, Any], resume: bool = True):
        self.path = path
        self.run = json.loads(json.dumps(dict(run), default=_to_builtin))
        self.rows: Dict[str, Dict[str, Any]] = {}
        self.resumed_rows = 0
        self.retried_tokens: List[str] = []
        os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
        if os.path.exists(path) and resume:
            self._load_existing()
        else:
            with open(path, "w", encoding="utf-8") as handle:
                handle.write(_encode({"journal": JOURNAL_KIND, "format_version": JOURNAL_VERSION, "run": self.run}) + "\n")
                handle.flush()
                os.fsync(handle.fileno())
        self._handle = open(path, "a", encoding="utf-8")

    def _load_existing(self) -> None:
        with open(self.path, "rb") as handle:
            data = handle.read()
        lines = data.split(b"\n")
        # everything after the last newline is a torn write of a killed process: cut it off
        complete_bytes = len(data) - len(lines[-1])
        if not lines or not lines[0].strip():
            raise JournalMismatchError(f"{self.path}: empty journal without a header; delete it or pass resume=false")
        try:
            header = json.loads(lines[0])
        except json.JSONDecodeError as error:
            raise JournalMismatchError(f"{self.path}: unreadable journal header ({error})") from error
        if header.get("journal") != JOURNAL_KIND or header.get("format_version") != JOURNAL_VERSION:
            raise JournalMismatchError(f"{self.path}: not a results journal of format {JOURNAL_VERSION}")
        if header.get("run") != self.run:
            raise JournalMismatchError(
                f"{self.path}: this output folder holds results of another run\n  journal: {header.get('run')}\n"
                f"  now:     {self.run}\nuse a new output_dir, or resume=false to start over"
            )
        for number, line in enumerate(lines[1:-1], start=2):
            if not line.strip():
                continue
            try:
                row = _decode(line)
            except json.JSONDecodeError as error:
                raise ValueError(f"{self.path}:{number}: corrupt journal line ({error})") from error
            self.rows[row["token"]] = row  # a token retried after a failure: its latest row counts
        # a failed row is no finished work: retry it (its cause - a missing cache, say - may be fixed by now)
        self.retried_tokens = sorted(t for t, r in self.rows.items() if r.get("valid") is False)
        for token in self.retried_tokens:
            del self.rows[token]
        self.resumed_rows = len(self.rows)
        if complete_bytes != len(data):
            with open(self.path, "r+b") as handle:
                handle.truncate(complete_bytes)

    def append(self, row: Mapping[str, Any]) -> None:
        """Record a finished row (ignored if the token is already journaled)."""
        token = row["token"]
        if token in self.rows:
            return
        line = _encode(row)
        self._handle.write(line + "\n")
        self._handle.flush()
        os.fsync(self._handle.fileno())
        self.rows[token] = _decode(line)

    def close(self) -> None:
        if not self._handle.closed:
            self._handle.close()

    def __enter__(self) -> "ResultsJournal":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def ordered_rows(self, tokens: List[str]) -> List[Dict[str, Any]]:
        """Rows for ``tokens`` in that order (tokens without a row are skipped)."""
        return [self.rows[t] for t in tokens if t in self.rows]


def journal_path(output_dir: str, name: Optional[str] = None) -> str:
    return os.path.join(output_dir, name or JOURNAL_NAME)
