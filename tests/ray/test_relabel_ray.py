"""``relabel --ray``: Ray Data over 2 engine actors gives the in-process engine's rewards."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("ray", reason="the ray extra is not installed")

from reward_service.config import Settings
from reward_service.tools.relabel import RelabelJob, find_episodes, relabel, relabel_with_ray
from tests.ray.conftest import tiny_settings
from tests.test_relabel import write_episodes

pytestmark = [
    pytest.mark.ray,
    pytest.mark.slow,
    # Ray Data's own DataContext warns about its own deprecated fields when it is pickled
    pytest.mark.filterwarnings("ignore::DeprecationWarning:ray.*"),
]
pq = pytest.importorskip("pyarrow.parquet")


def test_ray_relabel_on_two_actors_equals_in_process(ray_cluster: None, tmp_path: Path):
    from reward_service.app import build_engine

    write_episodes(tmp_path / "episodes")
    for index in range(3):  # more episodes than actors
        rng = np.random.default_rng(10 + index)
        frames = rng.integers(0, 256, (6, 160, 256, 3), dtype=np.uint8)
        np.savez(tmp_path / "episodes" / f"extra{index}.npz", frames=frames)
    episodes = find_episodes([tmp_path / "episodes"])
    settings = Settings(**tiny_settings(tmp_path / "cache"))
    in_process = RelabelJob(target="pig", maps=True, output=tmp_path / "local")
    relabel(episodes, in_process, engine=build_engine(settings))

    on_ray = RelabelJob(target="pig", maps=True, fmt="parquet", output=tmp_path / "ray")
    summary = relabel_with_ray(episodes, on_ray, settings=settings, actors=2, cpus_per_actor=0.5)
    assert summary.scored == episodes and summary.frames == 16 + 18
    for episode in episodes:
        name = episode.stem if episode.is_file() else episode.name
        table = pq.read_table(tmp_path / "ray" / f"{name}.rewards.parquet")
        with np.load(tmp_path / "local" / f"{name}.rewards.npz") as local:
            rewards = table.column("reward").to_numpy()
            maps = np.stack(table.column("map").to_numpy(zero_copy_only=False))
            assert np.all(local["rewards"] > 0)
            np.testing.assert_allclose(rewards, local["rewards"], atol=1e-6, rtol=0)
            np.testing.assert_allclose(maps, local["maps"].reshape(len(maps), -1), atol=1e-6)
        assert table.schema.metadata[b"synthetic"] == b"True"
    resumed = relabel_with_ray(episodes, on_ray, settings=settings, actors=2)
    assert not resumed.scored and resumed.skipped == episodes
