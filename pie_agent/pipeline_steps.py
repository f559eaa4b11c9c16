"""Resumable pipeline steps: a stamp file per step decides whether its work is reused, resumed or redone.

Each step has a *key*: a hash of its own settings and of the *run ids* of the steps it reads from (a fresh id
each time a step's work is done), so redoing an upstream step for whatever reason invalidates everything
downstream. Stamps live in ``<out>/steps/<name>.json``::

    {"name", "key", "status": "started" | "done", "run_id", "settings", "seconds", "outputs", "finished_at"}

Decision (:func:`plan_step`): no stamp -> ``run`` (clear leftovers first); same key and ``done`` -> ``reuse``;
same key and ``started`` (a killed run) -> ``resume`` in place (caches fill in missing files, training restarts
from ``last.ckpt``, scoring continues its journal); another key, or a ``done`` step whose output files have
been deleted since -> ``redo`` (clear the step's outputs, run).

A stamp writes every path inside the work folder relative to it (``@out/runs/anchors.npz``, also inside strings
such as ``agent.config.anchor_path=...``), and keys hash the settings in that form: a work folder moved or copied
elsewhere still reuses its steps, and reads its own files, not the original folder's. Stamps written before this
keep their absolute paths and their keys (still reused in place).
"""
from __future__ import annotations

import hashlib
import json
import re
import shutil
import sys
import time
import uuid
from pathlib import Path
from typing import Any, Callable, Dict, Iterable, List, Mapping, Optional, Sequence

import numpy as np

STAMP_DIR = "steps"
RUN, REUSE, RESUME, REDO = "run", "reuse", "resume", "redo"


def finite_json(value: Any) -> Any:
    """Strict-JSON copy: NaN / inf -> None, numpy scalars and arrays -> Python, tuples -> lists, Paths -> str."""
    if isinstance(value, Mapping):
        return {str(k): finite_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [finite_json(v) for v in value]
    if isinstance(value, np.ndarray):
        return finite_json(value.tolist())
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (np.floating, float)):
        return float(value) if np.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, Path):
        return str(value)
    return value


OUT_TOKEN = "@out"  # the work folder, in a stamp


def _within(root: str) -> "re.Pattern[str]":
    return re.compile(re.escape(root) + r"(?=/|$)")


def portable(value: Any, out: Path) -> Any:
    """JSON-able ``value`` with the work folder ``out`` written as :data:`OUT_TOKEN` wherever a string names a path
    inside it (whole or embedded, e.g. ``key=/work/a/runs/x``); other strings unchanged."""
    value, pattern = finite_json(value), _within(str(Path(out).resolve()))
    return _map_strings(value, lambda text: pattern.sub(OUT_TOKEN, text))


def localized(value: Any, out: Path) -> Any:
    """The inverse of :func:`portable` for the work folder the stamp is read in."""
    root, pattern = str(Path(out).resolve()), _within(OUT_TOKEN)
    return _map_strings(value, lambda text: pattern.sub(lambda _: root, text))


def _map_strings(value: Any, fn: Callable[[str], str]) -> Any:
    if isinstance(value, dict):
        return {k: _map_strings(v, fn) for k, v in value.items()}
    if isinstance(value, list):
        return [_map_strings(v, fn) for v in value]
    return fn(value) if isinstance(value, str) else value


def step_key(name: str, settings: Mapping[str, Any], upstream: Sequence[str] = ()) -> str:
    """16-hex-digit key of a step: its name, its settings (JSON, sorted) and the keys it depends on."""
    text = json.dumps({"name": name, "settings": finite_json(settings), "upstream": list(upstream)}, sort_keys=True)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:16]


def read_stamp(out: Path, name: str) -> Optional[Dict[str, Any]]:
    path = Path(out) / STAMP_DIR / f"{name}.json"
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as error:
        raise ValueError(f"step stamp {path} is unreadable ({error}); delete it or run with --fresh") from error


def write_stamp(out: Path, stamp: Mapping[str, Any]) -> Path:
    """Atomic write of ``<out>/steps/<name>.json``."""
    folder = Path(out) / STAMP_DIR
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{stamp['name']}.json"
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(finite_json(stamp), indent=2) + "\n", encoding="utf-8")
    tmp.replace(path)
    return path


def plan_step(stamp: Optional[Mapping[str, Any]], key: str, also: Sequence[str] = ()) -> str:
    """What to do with a step given its stamp (or None) and its current key (or one of ``also``, the keys stamps
    of older versions computed for the same work): run | reuse | resume | redo."""
    if stamp is None:
        return RUN
    if stamp.get("key") not in (key, *also):
        return REDO
    return REUSE if stamp.get("status") == "done" else RESUME


def remove_paths(paths: Iterable[Path], inside: Path) -> List[str]:
    """Delete files/folders, refusing anything outside ``inside`` (never delete what the pipeline does not own)."""
    inside = Path(inside).resolve()
    removed = []
    for path in paths:
        path = Path(path).resolve()
        if path == inside or inside not in path.parents:
            raise ValueError(f"refusing to delete {path}: not inside the pipeline folder {inside}")
        if path.is_dir():
            shutil.rmtree(path)
        elif path.exists():
            path.unlink()
        else:
            continue
        removed.append(str(path))
    return removed


class StepRunner:
    """Runs named steps with reuse/resume, prints ``[i/n] name: action`` and collects wall times.

    ``run(name, settings, upstream, owned, fn)``: ``owned`` are the paths the step writes (cleared on run/redo);
    ``fn(resume: bool) -> dict`` does the work and returns JSON-able outputs, stored in the stamp and returned
    (a reused step returns the stored outputs without calling ``fn``).
    """

    def __init__(self, out: Path, total_steps: int = 0, log: Callable[[str], None] = None):
        self.out = Path(out).resolve()
        self.total_steps = total_steps
        self.log = log or (lambda text: print(text, file=sys.stderr, flush=True))
        self.keys: Dict[str, str] = {}  # step -> run id of its finished work (what downstream keys hash)
        self.timings: Dict[str, Dict[str, Any]] = {}
        self._index = 0

    def run(self, name: str, settings: Mapping[str, Any], upstream: Sequence[str], owned: Sequence[Path],
            fn: Callable[[bool], Dict[str, Any]], title: str = "") -> Dict[str, Any]:
        missing = [u for u in upstream if u not in self.keys]
        if missing:
            raise RuntimeError(f"step {name!r} depends on {missing}, which have not run in this pipeline")
        upstream_ids = [self.keys[u] for u in upstream]
        settings = portable(settings, self.out)
        key = step_key(name, settings, upstream_ids)
        legacy = step_key(name, localized(settings, self.out), upstream_ids)  # stamps with absolute paths
        stamp = read_stamp(self.out, name)
        action = plan_step(stamp, key, also=(legacy,))
        self._index += 1
        counter = f"[{self._index}/{self.total_steps}]" if self.total_steps else f"[{self._index}]"
        label = f"{counter} {title or name}"
        lost = [str(p) for p in owned if not Path(p).exists()]
        if action == REUSE and lost:  # finished once, but its files were deleted since
            self.log(f"{label}: redoing, outputs missing: {lost[:2]}")
            action = REDO
        if action == REUSE:
            self.log(f"{label}: reused (finished {stamp.get('finished_at', '?')}, took {stamp.get('seconds', 0):.0f} s)")
            self.timings[name] = {"action": action, "seconds": 0.0, "original_seconds": stamp.get("seconds")}
            self.keys[name] = str(stamp.get("run_id") or key)
            return dict(localized(stamp.get("outputs") or {}, self.out))
        if action in (RUN, REDO):
            removed = remove_paths(owned, self.out)
            if removed:
                self.log(f"{label}: clearing {len(removed)} stale output(s) ({'settings changed' if action == REDO else 'no stamp'})")
        self.log(f"{label}: {'resuming' if action == RESUME else 'running'} ...")
        base = {"name": name, "key": key, "settings": settings}
        write_stamp(self.out, {**base, "status": "started"})
        start = time.perf_counter()
        outputs = fn(action == RESUME)
        seconds = time.perf_counter() - start
        run_id = uuid.uuid4().hex[:16]
        write_stamp(self.out, {**base, "status": "done", "run_id": run_id, "seconds": round(seconds, 1),
                               "outputs": portable(outputs, self.out),
                               "finished_at": time.strftime("%Y-%m-%d %H:%M:%S")})
        self.keys[name] = run_id
        self.timings[name] = {"action": action, "seconds": round(seconds, 1)}
        self.log(f"{label}: done in {seconds:.0f} s")
        return outputs

    def timing_table(self) -> str:
        """Plain-text table of this run's steps: action and wall seconds (0 for reused steps)."""
        lines = [f"{'step':<28}{'action':>8}{'seconds':>10}"]
        for name, info in self.timings.items():
            lines.append(f"{name:<28}{info['action']:>8}{info['seconds']:>10.1f}")
        lines.append(f"{'total':<28}{'':>8}{sum(i['seconds'] for i in self.timings.values()):>10.1f}")
        return "\n".join(lines)


__all__ = ["StepRunner", "plan_step", "step_key", "read_stamp", "write_stamp", "remove_paths", "finite_json",
           "portable", "localized", "OUT_TOKEN", "RUN", "REUSE", "RESUME", "REDO"]
