"""A run directory's names (docs/design.md §8): `run.json`, and one bag per session (`bag`, `bag_1`, …).

Everything that opens a run (training, resuming, reading its bags back) finds its parts here.
"""

from __future__ import annotations

from pathlib import Path

RUN_FILE = "run.json"


def bag_name(session: int) -> str:
    """Bag directory of a run's session: bag, bag_1, bag_2 and so on."""
    return "bag" if session == 0 else f"bag_{session}"


def run_bags(run_dir: Path) -> list[Path]:
    """The bag directories of a run, oldest first."""
    bags = []
    session = 0
    while (run_dir / bag_name(session)).exists():
        bags.append(run_dir / bag_name(session))
        session += 1
    return bags
