"""Resumable output folders (``job_folder``): settings written once and checked on resume, items
one file each, stale temporary files removed, damaged settings named with the fix."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from lpac_physics.job_folder import JobFolder, JobFolderError


def folder(root: Path, error: type[JobFolderError] = JobFolderError) -> JobFolder:
    return JobFolder(root, "settings.json", "items/item-{:03d}.json", error)


def test_a_new_folder_gets_its_settings_and_a_rerun_resumes_only_the_missing_items(tmp_path):
    job = folder(tmp_path / "job")
    job.start({"seed": 3}, lambda stored: stored == {"seed": 3}, "other settings")
    assert json.loads(job.settings_path.read_text()) == {"seed": 3}
    assert job.missing(3) == [0, 1, 2]
    job.item(1).parent.mkdir()
    job.item(1).write_text("{}")
    (job.item(1).parent / "item-002.json.x1.tmp").write_text("half")
    (job.root / "settings.json.x2.tmp").write_text("half")
    seen = []
    job.start({"seed": 3}, lambda stored: seen.append(stored) or True, "other settings")
    assert seen == [{"seed": 3}] and job.missing(3) == [0, 2]
    assert not list(job.root.rglob("*.tmp"))
    assert job.item(2) == tmp_path / "job" / "items" / "item-002.json"


class CustomError(JobFolderError):
    pass


def test_other_settings_and_damaged_settings_are_refused_with_the_fix(tmp_path):
    job = folder(tmp_path / "job", CustomError)
    job.start({"seed": 3}, lambda stored: True, "unused")
    with pytest.raises(CustomError, match=r"^holds other settings; use a new folder$"):
        job.start({"seed": 4}, lambda stored: stored["seed"] == 4,
                  "holds other settings; use a new folder")  # fmt: skip
    assert json.loads(job.settings_path.read_text()) == {"seed": 3}  # nothing lost
    job.settings_path.write_text('{"seed": ')
    with pytest.raises(CustomError, match=r"settings.json is not valid JSON .*use a new folder"):
        job.start({"seed": 3}, lambda stored: True, "unused")
    job.settings_path.write_text("[1, 2]")
    with pytest.raises(CustomError, match=r"settings\.json is not a JSON object"):
        job.settings("regenerate it")
    assert folder(tmp_path / "none").settings("unused") is None
