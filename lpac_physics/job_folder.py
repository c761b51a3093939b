"""Resumable output folders: the job's settings in one JSON file, one file per item.

A job (an evaluation, an expert dataset) writes its settings first, then every item (a world) to
a file of its own as soon as it is done, atomically (``atomic``), so an interrupted job leaves
only whole items and a rerun makes just the missing ones. A rerun with other settings is
refused, never mixed in; a job whose items do not depend on their number (world i of an
evaluation is the same world for any number of worlds) may accept a rerun with more or fewer.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from lpac_physics.atomic import strict_json, write_text_atomic


class JobFolderError(ValueError):
    """A folder that cannot be resumed as asked; the message says why and what to do."""


@dataclass(frozen=True)
class JobFolder:
    """``root`` with its settings file ``settings_name`` and item files ``item_name``.

    Attributes:
      root: the folder.
      settings_name: the settings file, relative to root ("settings.json").
      item_name: item i's file relative to root, a ``str.format`` pattern of i
        ("worlds/world-{:06d}.json").
      error: the exception raised for a bad or conflicting folder (a JobFolderError subclass
        of the caller's, so its users catch one type).
    """

    root: Path
    settings_name: str
    item_name: str
    error: type[JobFolderError] = JobFolderError

    @property
    def settings_path(self) -> Path:
        return self.root / self.settings_name

    def item(self, index: int) -> Path:
        return self.root / self.item_name.format(index)

    def missing(self, count: int) -> list[int]:
        """Items 0 .. count - 1 that have no file yet."""
        return [i for i in range(count) if not self.item(i).exists()]

    def settings(self, fix: str) -> dict[str, Any] | None:
        """The stored settings, None where there are none; ``fix`` ends the error line of a
        damaged file."""
        path = self.settings_path
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            return None
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise self.error(f"{path} is not valid JSON ({exc}); {fix}") from None
        if not isinstance(data, dict):
            raise self.error(f"{path} is not a JSON object; {fix}")
        return data

    def start(self, settings: dict[str, Any], same: Callable[[dict[str, Any]], bool],
              conflict: str, record_new: bool = False) -> None:  # fmt: skip
        """Opens the folder for ``settings``: writes them into a new folder, or checks a stored
        one with ``same(stored)`` (raising ``conflict`` where it is false); with
        ``record_new``, stored settings that ``same`` accepts but differ (another number of
        worlds) are replaced by ``settings``. Removes the temporary files of writes that were
        interrupted."""
        if self.root.exists() and not self.root.is_dir():
            raise self.error(f"{self.root} is a file; name a folder (it is created if missing)")
        stored = self.settings(f"delete it to start again, or use a new folder ({self.root})")
        if stored is not None and not same(stored):
            raise self.error(conflict)
        text = strict_json(settings, indent=1) + "\n"
        if stored is None or (record_new and json.loads(text) != stored):
            write_text_atomic(self.settings_path, text)
        for folder in {self.root, self.item(0).parent}:
            for stale in folder.glob("*.tmp"):
                stale.unlink()
