"""Fixtures shared by test files."""

import pytest


@pytest.fixture(scope="module")
def tiny_lab(tmp_path_factory):
    """24 lab images in two shards (seed 3): enough for a training run of one or two epochs."""
    from gatenav.perception.offline.datasets.generate import generate_dataset
    from gatenav.perception.offline.datasets.spec import DatasetConfig

    d = tmp_path_factory.mktemp("lab")
    generate_dataset(DatasetConfig(domain="lab", n=24, shard_size=12, seed=3), d, workers=1)
    return d
