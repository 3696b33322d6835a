"""`era bench --executor ray` on a real two-node Ray cluster gives the local run's rows."""

import json

import pytest

from era.cli.main import main

ARGS = ["bench", "--methods", "vpf", "--blocks", "medium", "--episodes", "3", "--max-steps", "120", "--quiet"]
TIMING = {"reaction_time_ms", "wall_s"}


def rows(out):
    data = json.loads((out / "results.json").read_text())
    strip = lambda r: {k: v for k, v in r.items() if k not in TIMING}  # noqa: E731
    return [strip(r) for r in data["rows"]], [strip(e) for e in data["episodes"]], data["meta"]["executor"]


@pytest.fixture
def two_node_cluster():
    pytest.importorskip("ray")
    import ray
    from ray.cluster_utils import Cluster

    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False})
    cluster.add_node(num_cpus=1)
    try:
        yield cluster
    finally:
        ray.shutdown()
        cluster.shutdown()


@pytest.mark.xdist_group("ray-and-reproduction")
def test_bench_on_a_two_node_ray_cluster_matches_the_local_run(tmp_path, two_node_cluster):
    import ray

    assert main([*ARGS, "--workers", "1", "--out", str(tmp_path / "local")]) == 0
    assert main([*ARGS, "--executor", "ray", "--address", two_node_cluster.address,
                 "--out", str(tmp_path / "ray")]) == 0
    local, on_ray = rows(tmp_path / "local"), rows(tmp_path / "ray")
    assert local[2] == "local" and on_ray[2] == "ray"
    assert on_ray[:2] == local[:2]
    ray.init(address=two_node_cluster.address, include_dashboard=False, log_to_driver=False)
    assert sum(n["Alive"] for n in ray.nodes()) == 2
