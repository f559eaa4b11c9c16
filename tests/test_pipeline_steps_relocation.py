"""pie_agent.pipeline_steps: a work folder moved or copied elsewhere reuses its steps and reads its own files."""
from __future__ import annotations

import json
import shutil

from pie_agent.pipeline_steps import StepRunner, localized, portable, read_stamp, step_key, write_stamp


def _runner(out):
    return StepRunner(out, log=lambda text: None)


def _two_steps(out, calls):
    """An ``anchors`` step writing a file, and a ``train`` step whose settings embed that file's path."""
    runner = _runner(out)

    def anchors(resume):
        calls.append("anchors")
        (out / "runs").mkdir(parents=True, exist_ok=True)
        (out / "runs" / "anchors.npz").write_text(str(out))  # which folder wrote it
        return {"path": str(out / "runs" / "anchors.npz"), "counts": {"all": 3}}

    made = runner.run("anchors", {"k": 20}, [], [out / "runs" / "anchors.npz"], anchors)

    def train(resume):
        calls.append("train")
        return {"checkpoint": str(out / "runs" / "last.ckpt"), "read": open(made["path"]).read()}

    settings = {"overrides": [f"agent.config.anchor_path={made['path']}", "lr=0.0007"]}
    return made, runner.run("train", settings, ["anchors"], [], train)


def test_a_copied_work_folder_reuses_its_steps_and_reads_its_own_files(tmp_path):
    calls = []
    first, second = tmp_path.resolve() / "learn34", tmp_path.resolve() / "learn35"
    _two_steps(first, calls)
    stamp = read_stamp(first, "train")
    assert stamp["settings"]["overrides"][0] == "agent.config.anchor_path=@out/runs/anchors.npz"
    assert str(first) not in json.dumps(stamp) and read_stamp(first, "anchors")["outputs"]["path"] == \
        "@out/runs/anchors.npz"
    shutil.copytree(first, second)
    made, trained = _two_steps(second, calls)
    assert calls == ["anchors", "train"]  # nothing redone in the copy
    assert made["path"] == str(second / "runs" / "anchors.npz") and made["counts"] == {"all": 3}
    assert trained["checkpoint"] == str(second / "runs" / "last.ckpt")
    shutil.rmtree(first)  # the copy no longer needs the original
    assert _two_steps(second, calls)[0]["path"] == str(second / "runs" / "anchors.npz") and len(calls) == 2


def test_stamps_written_with_absolute_paths_are_still_reused_in_place(tmp_path):
    """A folder from before the relative stamps: its key hashed the absolute settings; same work, so reused."""
    out = tmp_path.resolve() / "old"
    (out / "runs").mkdir(parents=True)
    (out / "runs" / "anchors.npz").write_text("old")
    absolute = {"overrides": [f"agent.config.anchor_path={out / 'runs' / 'anchors.npz'}"]}
    write_stamp(out, {"name": "train", "key": step_key("train", absolute, []), "status": "done", "run_id": "r1",
                      "outputs": {"checkpoint": str(out / "runs" / "last.ckpt")}})
    calls = []
    outputs = _runner(out).run("train", absolute, [], [], lambda resume: calls.append(1) or {})
    assert calls == [] and outputs == {"checkpoint": str(out / "runs" / "last.ckpt")}


def test_portable_touches_only_paths_inside_the_folder(tmp_path):
    out = tmp_path / "learn3"
    value = {"a": str(out / "x"), "b": f"k={out}/y", "c": str(tmp_path / "learn35" / "z"), "d": str(out), "e": 3,
             "f": [str(out / "w"), "plain"]}
    moved = portable(value, out)
    assert moved == {"a": "@out/x", "b": "k=@out/y", "c": str(tmp_path / "learn35" / "z"), "d": "@out", "e": 3,
                     "f": ["@out/w", "plain"]}  # learn35 is not inside learn3
    assert localized(moved, tmp_path / "elsewhere")["a"] == str(tmp_path / "elsewhere" / "x")
    assert localized(moved, out) == value
