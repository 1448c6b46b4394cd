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


@pytest.fixture(scope="session")
def oblique_lab(tmp_path_factory):
    """48 close, oblique lab views with 2-4 visible corners (seed 3): some corners self-hidden (corner_state 5)."""
    from gatenav.perception.offline.datasets.generate import generate_dataset
    from gatenav.perception.offline.datasets.spec import DatasetConfig

    d = tmp_path_factory.mktemp("oblique")
    generate_dataset(DatasetConfig(domain="lab", n=48, shard_size=48, seed=3, bearing_deg=60.0, distance_m=(0.8, 2.0),
                                   pose_source="random", visibility_mix=(0.2, 0.4, 0.4, 0.0, 0.0)), d, workers=1)
    return d
