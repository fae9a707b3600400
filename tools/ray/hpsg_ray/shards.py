"""The seeded split of an evaluation into shards (pure; no Ray)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Shard:
    """Episodes ``first_seed .. first_seed + episodes - 1`` of an evaluation."""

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


def split(episodes: int, first_seed: int, shard_size: int) -> list[Shard]:
    """Consecutive shards of ``shard_size`` episodes (the last may be shorter).

    Episode ``i`` of the evaluation always has seed ``first_seed + i``, whatever the shard
    size: a run's episodes are functions of their seeds, so any split reproduces the single
    run.
    """
    if episodes < 1:
        raise ValueError(f"--episodes must be at least 1, got {episodes}")
    if shard_size < 1:
        raise ValueError(f"--shard-size must be at least 1, got {shard_size}")
    if first_seed < 0:
        raise ValueError(f"--seed must be non-negative, got {first_seed}")
    return [
        Shard(first_seed + start, min(shard_size, episodes - start))
        for start in range(0, episodes, shard_size)
    ]
