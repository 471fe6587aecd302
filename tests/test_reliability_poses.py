"""Big poses files: slow (the network runs ~50 ms an image; the 10,000-image run takes minutes)."""
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

from mugcli.cli import main

pytestmark = pytest.mark.slow


def person(i: int) -> dict:
    """One standing person, shifted by i % 50 px so that the images differ."""
    dx = i % 50
    rows = [[300 + dx + 10 * (j % 2), 100 + 20 * j, 0.9] for j in range(17)]
    return {"keypoints": rows, "score": 0.9}


@pytest.mark.skipif(os.environ.get("MUG_LONG_TESTS") != "1", reason="minutes of network runs: MUG_LONG_TESTS=1")
def test_10000_images_5_percent_bad(tmp_path):
    """Every good image gets its result folder, every bad entry is in failures.jsonl, at most 50 error lines."""
    faults = [lambda e: {**e, "name": 7}, lambda e: {**e, "width": "wide"},
              lambda e: {**e, "people": [{"keypoints": [[1, 2, 1]] * 5}]}, lambda e: {**e, "intrinsics": {"fx": -1}},
              lambda e: {**e, "people": [{**e["people"][0], "score": 1e308}]}]
    images, bad = [], set()
    for i in range(10_000):
        entry = {"name": f"im{i:05d}.jpg", "width": 640, "height": 480, "people": [person(i)]}
        if i % 20 == 3:
            bad.add(i)
            entry = faults[(i // 20) % len(faults)](entry)
        images.append(entry)
    p = tmp_path / "poses.json"
    p.write_text(json.dumps({"images": images}))
    out = tmp_path / "out"
    r = CliRunner().invoke(main, ["infer", "--poses", str(p), "--out", str(out), "--format", "none"])
    assert r.exit_code == 1 and (r.exception is None or isinstance(r.exception, SystemExit)), r.output
    assert "10000 images: 9500 done (9500 people), 0 skipped (already done), 500 failed" in r.output
    errors = [line for line in r.output.splitlines() if line.startswith("error:")]
    assert len(errors) == 51 and errors[-1].startswith("error: 450 more failures not shown")
    for i in range(10_000):
        folder = out / f"im{i:05d}"
        assert folder.is_dir() != (i in bad), i
    res = json.loads((out / "im00000" / "result.json").read_text())
    assert len(res["people"]) == 1 and res["image"] == {"name": "im00000.jpg", "width": 640, "height": 480}
    lines = [json.loads(line) for line in (out / "failures.jsonl").read_text().splitlines()]
    listed = {int(x["error"].split("images[")[1].split("]")[0]) for x in lines}
    assert len(lines) == 500 and listed == bad


def test_a_50_mb_file_of_ones_stops_fast_in_bounded_memory(tmp_path):
    """The whole file is parsed (json), then 1000 bad entries stop it: ~2 s, ~300 MB peak, in a fresh process."""
    p = tmp_path / "ones.json"
    p.write_text("{\"images\": [" + ",".join(["1"] * 25_000_000) + "]}")
    code = ("import sys, time; from mugcli.poses import load_poses; from mugcli.errors import MugError\n"
            "t = time.time(); bad = []\n"
            "try:\n    load_poses(sys.argv[1], on_error=bad.append)\nexcept MugError as e:\n    print(e)\n"
            # VmHWM: this process's own peak (ru_maxrss would carry the parent's peak across exec)
            "hwm = [ln.split()[1] for ln in open('/proc/self/status') if ln.startswith('VmHWM')][0]\n"
            "print(len(bad), time.time() - t, hwm)")
    r = subprocess.run([sys.executable, "-c", code, str(p)], capture_output=True, text=True, timeout=120)
    msg, stats = r.stdout.strip().splitlines()
    assert msg == f"{p}: more than 1000 bad entries; is this a poses file?" and r.stderr == ""
    n, seconds, rss_kib = stats.split()
    assert int(n) == 1000 and float(seconds) < 20 and int(rss_kib) < 1024 * 1024


def _vm(field: str) -> str:
    return f"[int(ln.split()[1]) for ln in open('/proc/self/status') if ln.startswith('{field}')][0]"


def test_the_50_mb_file_through_the_command(tmp_path):
    """The command prints one line for it, exit 1, and writes nothing but the (empty) --out; its peak memory is
    measured in its own process (this test process's ru_maxrss is its lifetime peak: it could never fail)."""
    p = tmp_path / "ones.json"
    p.write_text("[" + ",".join(["1"] * 25_000_000) + "]")
    meta = tmp_path / "meta.json"
    meta.write_text(json.dumps({"images": [{"id": 1, "file_name": "a.jpg", "width": 10, "height": 10}]}))
    code = (f"import atexit; atexit.register(lambda: print({_vm('VmHWM')}))\n"
            "from mugcli.cli import main; main()")
    r = subprocess.run([sys.executable, "-c", code, "infer", "--poses", str(p), "--coco-images", str(meta), "--out",
                        str(tmp_path / "o")], capture_output=True, text=True, timeout=300)
    assert r.returncode == 1 and r.stderr == f"error: {p}: more than 1000 bad entries; is this a poses file?\n"
    peak_mb = int(r.stdout) / 1024
    assert peak_mb < 100 + 3 * 48, peak_mb  # the text (twice, while it is decoded) and the entries read: no tree


def test_reading_a_poses_file_takes_about_twice_its_size(tmp_path):
    """Issue 25: a 480 MB file took 5.5 GB (the whole JSON tree); read entry by entry, what stays is the text and
    the arrays. 16 MiB of 100-people images, read in a fresh process: its peak above what it held before < 2.5 x."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    from bench_poses_memory import write_ours

    p = tmp_path / "p.json"
    n = write_ours(p, 16 * 2**20, 100)
    code = ("import sys; from mugcli.poses import load_poses\n"
            f"before = {_vm('VmRSS')}; entries = load_poses(sys.argv[1])\n"
            f"print(len(entries), before, {_vm('VmHWM')})")
    r = subprocess.run([sys.executable, "-c", code, str(p)], capture_output=True, text=True, timeout=600)
    count, before, peak = map(int, r.stdout.split())
    size_mb = p.stat().st_size / 2**20
    assert count == n and (peak - before) / 1024 < 2.5 * size_mb, ((peak - before) / 1024, size_mb)
