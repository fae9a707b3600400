"""How a run is cut into shards (pure; no Ray).

An evaluation is cut by seed: episode ``i`` of an evaluation from seed ``S0`` always has
seed ``S0 + i``. A collection is cut by episode index: its episodes are seeded by
``(collection seed, episode)``. Either way a shard's episodes are the same whatever the
shard size, so any split reproduces the single run.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Shard:
    """Evaluation episodes with seeds ``first_seed .. first_seed + episodes - 1``."""

    first_seed: int
    episodes: int

    @property
    def last_seed(self) -> int:
        return self.first_seed + self.episodes - 1

    @property
    def name(self) -> str:
        # The same folder name as hpsg-train's local chunks (eval/chunks/seeds-A-B).
        return f"seeds-{self.first_seed}-{self.last_seed}"

    def sim_args(self) -> list[str]:
        return ["--episodes", str(self.episodes), "--seed", str(self.first_seed)]


@dataclass(frozen=True)
class EpisodeRange:
    """Collection episodes ``first .. first + count - 1`` (indices, not seeds)."""

    first: int
    count: int

    @property
    def last(self) -> int:
        return self.first + self.count - 1

    @property
    def name(self) -> str:
        return f"episodes-{self.first}-{self.last}"

    def collect_args(self) -> list[str]:
        return ["--first-episode", str(self.first), "--episodes", str(self.count)]


def _ranges(total: int, start: int, size: int, what: str) -> list[tuple[int, int]]:
    if total < 1:
        raise ValueError(f"--episodes must be at least 1, got {total}")
    if size < 1:
        raise ValueError(f"--shard-size must be at least 1, got {size}")
    if start < 0:
        raise ValueError(f"{what} must be non-negative, got {start}")
    return [(start + k, min(size, total - k)) for k in range(0, total, size)]


def split(episodes: int, first_seed: int, shard_size: int) -> list[Shard]:
    """An evaluation's consecutive shards of ``shard_size`` episodes (the last may be shorter)."""
    return [Shard(s, n) for s, n in _ranges(episodes, first_seed, shard_size, "--seed")]


def split_episodes(episodes: int, first_episode: int, shard_size: int) -> list[EpisodeRange]:
    """A collection's consecutive shards of ``shard_size`` episodes (the last may be shorter)."""
    return [EpisodeRange(s, n) for s, n in _ranges(episodes, first_episode, shard_size, "--first-episode")]
