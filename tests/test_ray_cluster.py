"""The Ray engine on a cluster of several nodes, simulated on this machine (ray.cluster_utils.Cluster).

Every node and the driver are on 127.0.0.1 (tests/conftest.py sets RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0; the node
addresses are asserted). Three single-CPU nodes write the local engine's files; a node removed mid-run loses
nothing that a rerun does not complete."""
import logging
import shutil
import threading
import time

import cv2
import numpy as np
import pytest

from mugcli import app, distributed, engine
from tests.conftest import SHARED_DATA
from tests.test_distributed import _files, _same_file

REAL = [SHARED_DATA / "images" / p for p in ("mhp/10084.jpg", "crowdpose/103319.jpg", "mpii/004645041.jpg")]
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def cluster():
    """A head and two worker nodes, 1 CPU each, all on loopback; the driver joined to it."""
    ray = pytest.importorskip("ray")
    from ray.cluster_utils import Cluster

    c = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False})
    workers = [c.add_node(num_cpus=1) for _ in range(2)]
    c.wait_for_nodes()
    ray.init(address=c.address, log_to_driver=False, logging_level=logging.WARNING)
    try:
        alive = [n for n in ray.nodes() if n["Alive"]]
        assert len(alive) == 3 and {n["NodeManagerAddress"] for n in alive} == {"127.0.0.1"}, alive
        assert c.address.startswith("127.0.0.1:"), c.address
        yield ray, c, workers
    finally:
        ray.shutdown()
        c.shutdown()


@pytest.fixture(scope="module")
def photos(tmp_path_factory):
    """18 images: the 3 real photos six times when ../shared is there (people to place), else drawn ones."""
    folder = tmp_path_factory.mktemp("cluster_photos")
    if all(p.is_file() for p in REAL):
        for k in range(6):
            for p in REAL:
                shutil.copyfile(p, folder / f"{k}_{p.name}")
    else:
        rng = np.random.default_rng(0)
        for k in range(18):
            img = rng.integers(0, 255, (240, 320, 3), np.uint8)
            cv2.imwrite(str(folder / f"{k:02d}.png"), img)
    return folder


@pytest.fixture(scope="module")
def local(photos, tmp_path_factory):
    out = tmp_path_factory.mktemp("cluster_local")
    job = app.InferJob(out=out)
    report = engine.run_images(job, app.Worker(job), [photos], processes=1)
    assert report.done == 18 and not report.failures
    return out


def test_three_single_cpu_nodes_write_the_local_engines_files(cluster, photos, local, tmp_path):
    ray, _, _ = cluster
    report = distributed.run(app.InferJob(out=tmp_path / "ray"), [photos])
    assert report.done == 18 and not report.failures and not report.stopped
    assert _files(tmp_path / "ray") == _files(local)
    for f in sorted(_files(local)):
        _same_file(local / f, tmp_path / "ray" / f)
    hosts = {n["NodeManagerAddress"] for n in ray.nodes() if n["Alive"]}
    assert hosts == {"127.0.0.1"}


def test_a_node_removed_mid_run_loses_nothing_a_rerun_does_not_complete(cluster, photos, local, tmp_path):
    ray, c, workers = cluster
    out = tmp_path / "ray"
    seen = {}

    def remove_when_started():
        t_end = time.time() + 120
        while time.time() < t_end:
            done = len(list(out.glob("*/result.json"))) if out.is_dir() else 0
            if done >= 1:
                seen["done_at_removal"] = done
                c.remove_node(workers[-1])
                return
            time.sleep(0.05)

    killer = threading.Thread(target=remove_when_started)
    killer.start()
    first = distributed.run(app.InferJob(out=out), [photos])
    killer.join()
    assert 1 <= seen.get("done_at_removal", 0) < 18, seen  # the node went while images were still to do
    assert not first.failures or first.stopped  # a lost node is Ray's fault, never an image's
    again = distributed.run(app.InferJob(out=out), [photos])  # the rerun completes
    assert again.done + again.skipped == 18 and not again.failures and not again.stopped
    assert again.skipped == first.done
    assert _files(out) == _files(local)
    for f in sorted(_files(local)):
        _same_file(local / f, out / f)
