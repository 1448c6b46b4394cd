"""Gate datasets: rendered in the SITL world, randomized, labelled by projection.

Modules, one job each:

* ``spec``     the generator config (``DatasetConfig``), domains' names, the visibility mix and the
               stratified per-sample class plan. No PyBullet.
* ``format``   the on-disk format: shards, manifest, checksums, a numpy reader. No PyBullet, no torch.
* ``reader``   a streaming ``torch.utils.data.IterableDataset`` over the shards (the only torch import).
* ``inspect``  statistics and a contact sheet with the labels drawn.
* ``cli``      ``dataset generate`` / ``dataset inspect`` (``register(subparsers)``).

Generation only (these, and only these, import ``gatenav.sitl``; tests/test_architecture.py keeps it so):

* ``domains``  the synthetic / synthetic_wide / lab / unseen scene specs and what is held out.
* ``poses``    camera pose sampling (random spawns, the paper-like grid sweep, partial views).
* ``labels``   corners, visibility (ray test + segmentation mask), relative pose.
* ``generate`` shard generation in parallel worker processes.

Importing this package (or ``format``, ``reader``, ``inspect``, ``augment``) never imports
``gatenav.sitl``: the runtime detector stays free of the simulator. See docs/datasets.md.
"""
