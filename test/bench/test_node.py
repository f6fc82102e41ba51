"""``bench_node`` smoke test: the node in its own process, tiny untrained models, one request."""

import physgen_ros.resources
from physgen_ros.bench.node import bench_node


def test_bench_node_without_a_shipped_checkpoint_runs_tiny_models(monkeypatch):
    def missing():
        raise FileNotFoundError("no shipped Stage A model (test)")

    monkeypatch.setattr(physgen_ros.resources, "default_checkpoint", missing)
    out = bench_node(repeats=1, steps=2, idle_s=2.0)
    assert out["bench"] == "node" and "tiny untrained" in out["model"]
    lo, mid, hi = (out[f"trigger_to_marker_ms_{k}"] for k in ("min", "median", "max"))
    assert 0 < lo <= mid <= hi
    # the floor: the same reconstruction without ROS, before and after the node
    assert len(out["offline_ms"]) == 2 and all(t > 0 for t in out["offline_ms"])
    assert out["trigger_over_offline"] == round(mid / out["offline_ms_median"], 2)
    assert 0 <= out["idle_cpu_percent"] < 100 * out["cpu_count"]
    assert out["peak_rss_mb"] > 100 and out["faces"] > 0
    assert out["node_input_rates_hz"]["image"] > 0  # the stream reached the node
