"""Shares of a catalogue for N independent jobs (`--shard I/N`): a Slurm array, N machines
or N Ray tasks each take one share, and their outputs merge into what one job writes.

Every job computes the same partition from the same catalogue (object ids and mesh file
sizes), so no job needs to talk to another (docs/scaling.md).
"""

from __future__ import annotations

import heapq
from dataclasses import dataclass
from pathlib import Path

# A mesh of this many bytes costs one more object's worth of work (loading, decimating and
# rendering grow with it); below it, objects cost about the same.
BYTES_PER_OBJECT = 10 * 2**20


@dataclass(frozen=True)
class Share:
    """Share `index` (1-based) of `count`."""

    index: int
    count: int

    def __post_init__(self) -> None:
        if not 1 <= self.index <= self.count:
            raise ValueError(f"--shard must be I/N with 1 <= I <= N, got {self.index}/"
                             f"{self.count}")

    @classmethod
    def parse(cls, text: str) -> Share:
        """'2/4' -> Share(2, 4); ValueError naming the form otherwise."""
        try:
            index, count = (int(part) for part in text.split("/"))
        except ValueError:
            raise ValueError(f"--shard must be I/N (e.g. 2/4: the second of four shares), "
                             f"got {text!r}") from None
        return cls(index, count)

    @property
    def tag(self) -> str:
        """File-name form: '2-of-4'."""
        return f"{self.index}-of-{self.count}"


def object_cost(size_bytes: int | None) -> float:
    """Relative work of one object with a mesh file of `size_bytes` (None: unknown)."""
    return 1.0 + (size_bytes or 0) / BYTES_PER_OBJECT


def file_cost(path: Path) -> float:
    """object_cost of the mesh file at `path`; an unreadable or absent one costs as an
    unknown size (its share reports it, or the CAD folder is elsewhere)."""
    try:
        return object_cost(Path(path).stat().st_size)
    except OSError:
        return object_cost(None)


def partition(costs: dict[str, float], count: int) -> list[list[str]]:
    """Split object ids into `count` lists of about equal total cost: the costliest first,
    each to the lightest list so far (ties: the lower list, then the lower id), so the
    result depends only on `costs`. Each list is sorted."""
    loads = [(0.0, i) for i in range(count)]
    shares: list[list[str]] = [[] for _ in range(count)]
    for object_id in sorted(costs, key=lambda o: (-costs[o], o)):
        load, i = heapq.heappop(loads)
        shares[i].append(object_id)
        heapq.heappush(loads, (load + costs[object_id], i))
    return [sorted(s) for s in shares]


def select_share(costs: dict[str, float], share: Share | None) -> set[str]:
    """The object ids of `share` (all of them for None)."""
    if share is None:
        return set(costs)
    return set(partition(costs, share.count)[share.index - 1])
