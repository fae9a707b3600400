"""hpsg-ray: evaluations and preference collections of the HPSG cell spread over a Ray cluster.

An evaluation of N episodes from seed S0 is split into seeded shards of K episodes; each
shard is one ``hpsg sim`` run, a Ray task with a CPU reservation, on whichever node Ray
places it. The driver keeps each shard's final ``report.json`` under ``OUT/shards/`` with a
``shard.json`` (tries, node, why earlier tries failed) and merges them with ``hpsg report
merge`` into ``OUT/report.json`` + ``OUT/report.html``: the single run's format, counts
summed, rates recomputed from the counts by the same code that writes a single run's.

A collection is split into shards of episodes; each shard is one ``hpsg-train collect``
into its own database, and the databases are merged by state key with ``hpsg-train prefs
merge`` into ``OUT/prefs.sqlite``.

Modules: ``shards`` (the splits, pure), ``jobs`` (what a shard runs and how what it returns
is checked, pure), ``executor`` (Ray tasks, the node check, retries), ``cli`` (the
``hpsg-ray`` command), ``local`` (a cluster on this machine, for tests and trials),
``netns`` (loopback inside a fresh network namespace, for the tests).
"""
