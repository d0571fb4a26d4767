"""The episodes a demo generation has kept so far, on disk, so that a killed `generate-demos` resumes.

Beside the store, `<suite>/.<task>.zarr.partial/` holds one `.npz` per kept episode (plain arrays,
read back with `allow_pickle=False`) and `progress.json`: the attempts made, the successes and
first-success steps counted so far, the kept episodes' seeds and CRC-32s, and the settings they were
made with. Each episode file is written atomically before the `progress.json` that lists it, so a
kill at any moment loses at most the attempt in flight. A re-run with the same settings continues at
the next attempt; since attempt seeds depend only on (seed, task, attempt), the store it writes is the
one an uninterrupted run writes. The number of episodes asked for is not one of those settings: it only
says where a generation stops, so a re-run with another `--episodes` continues too. The folder goes
once the store is written.
"""

from __future__ import annotations

import shutil
import sys
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mbabench.demos.store import array_crc32
from mbabench.errors import MbabenchError
from mbabench.io import atomic_path, read_json, write_json

PROGRESS = "progress.json"
# Settings that do not change which episodes are kept, only how many: the attempts, their seeds and the
# filter are the same for any count, so the episodes kept for one count are the first ones of another.
STOPPING_SETTINGS = ("episodes",)


def _same_generation(a: dict, b: dict) -> bool:
    if not isinstance(a, dict):
        raise TypeError("settings are not a mapping")
    return ({k: v for k, v in a.items() if k not in STOPPING_SETTINGS}
            == {k: v for k, v in b.items() if k not in STOPPING_SETTINGS})


@dataclass
class Progress:
    """Where a task's generation stands: what `generate_task` counts, plus the kept episodes."""

    attempts: int = 0
    successes: int = 0
    first_success_steps: list[int] = field(default_factory=list)
    episodes: list[dict[str, np.ndarray]] = field(default_factory=list)
    seeds: list[int] = field(default_factory=list)
    # (attempts, successes, first-success steps counted) when each kept episode was kept: a generation
    # asked for fewer episodes than are kept is cut back to where a run with that count stops. None: a
    # folder from before these were recorded.
    marks: list[tuple[int, int, int]] | None = field(default_factory=list)

    def keep(self, episode: dict[str, np.ndarray], seed: int) -> None:
        self.episodes.append(episode)
        self.seeds.append(seed)
        if self.marks is not None:
            self.marks.append((self.attempts, self.successes, len(self.first_success_steps)))

    def cut_to(self, n: int) -> bool:
        """The progress of a generation that stops at its `n`-th kept episode; False where unknown (no marks)."""
        if self.marks is None or len(self.marks) < n:
            return False
        self.attempts, self.successes, first = self.marks[n - 1]
        self.first_success_steps = self.first_success_steps[:first]
        del self.episodes[n:], self.seeds[n:], self.marks[n:]
        return True


def partial_path(store: Path) -> Path:
    return store.with_name(f".{store.name}.partial")


class PartialStore:
    """The `.partial` folder of one store, for one set of generation settings."""

    def __init__(self, store: Path, settings: dict):
        self.folder, self.settings = partial_path(Path(store)), settings
        self._crcs: list[dict[str, int]] = []

    def resume(self) -> Progress:
        """The progress a killed run with these settings left; a fresh one when there is none (or it was
        made with other settings, which are not mixed into this store: a notice says it starts over)."""
        path = self.folder / PROGRESS
        if not path.exists():
            return Progress()
        try:
            state = read_json(path)
            if not _same_generation(state["settings"], self.settings):
                print(f"notice: {self.folder}: made with other settings; starting this task over", file=sys.stderr,
                      flush=True)
                self.clear()
                return Progress()
            progress = Progress(int(state["attempts"]), int(state["successes"]),
                                [int(s) for s in state["first_success_steps"]])
            for i, kept in enumerate(state["kept"]):
                progress.episodes.append(self._read(i, kept["crc32"]))
                progress.seeds.append(int(kept["seed"]))
                self._crcs.append(kept["crc32"])
                if "mark" in kept and progress.marks is not None:
                    progress.marks.append(tuple(int(x) for x in kept["mark"]))
                else:
                    progress.marks = None
        except (MbabenchError, KeyError, TypeError, ValueError, OSError, EOFError, zipfile.BadZipFile) as e:
            print(f"notice: {self.folder}: unreadable ({str(e)[:120]}); starting this task over", file=sys.stderr,
                  flush=True)
            self.clear()
            return Progress()
        return progress

    def save(self, progress: Progress, new_episode: bool) -> None:
        """Record `progress` after an attempt; with `new_episode`, its last kept episode is written first."""
        if new_episode:
            i = len(progress.episodes) - 1
            episode = progress.episodes[i]
            with atomic_path(self._file(i), suffix=".npz") as tmp:
                with open(tmp, "wb") as f:
                    np.savez_compressed(f, **episode)
            self._crcs.append({k: array_crc32(v) for k, v in episode.items()})
        write_json(self.folder / PROGRESS, {
            "settings": self.settings, "attempts": progress.attempts, "successes": progress.successes,
            "first_success_steps": progress.first_success_steps,
            "kept": [{"seed": s, "crc32": c, **({"mark": list(m)} if m is not None else {})}
                     for s, c, m in zip(progress.seeds, self._crcs, self._marks(progress))]})

    @staticmethod
    def _marks(progress: Progress) -> list:
        marks = progress.marks
        return marks if marks is not None and len(marks) == len(progress.seeds) else [None] * len(progress.seeds)

    def clear(self) -> None:
        shutil.rmtree(self.folder, ignore_errors=True)
        self._crcs = []

    def _file(self, i: int) -> Path:
        return self.folder / f"episode_{i:06d}.npz"

    def _read(self, i: int, crcs: dict[str, int]) -> dict[str, np.ndarray]:
        with np.load(self._file(i), allow_pickle=False) as z:
            episode = {k: np.asarray(z[k]) for k in z.files}
        if {k: array_crc32(v) for k, v in episode.items()} != crcs:
            raise MbabenchError(f"{self._file(i)} does not match its recorded checksum")
        return episode
