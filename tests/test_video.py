import json
import struct

import numpy as np
import pytest
import trimesh
from click.testing import CliRunner

from mugcli.anim import TrackAnimation, export_mesh_animation
from mugcli.cli import main
from mugcli.joints import ROOT
from tests.conftest import SHARED_DATA
from tests.test_track import POSE19

CLIP = SHARED_DATA / "video" / "posetrack18_000001_mpiinew_test" / "000001_mpiinew_test.mp4"


def run(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def glb_json(data: bytes) -> tuple[dict, bytes]:
    """A GLB's JSON chunk and its binary chunk."""
    n = struct.unpack_from("<I", data, 12)[0]
    doc = json.loads(data[20:20 + n])
    return doc, data[20 + n + 8:]


def read_accessor(doc, binary, i) -> np.ndarray:
    a = doc["accessors"][i]
    v = doc["bufferViews"][a["bufferView"]]
    width = {"SCALAR": 1, "VEC3": 3}[a["type"]]
    dtype = {5126: "<f4", 5125: "<u4", 5123: "<u2"}[a["componentType"]]
    start = v["byteOffset"] + a.get("byteOffset", 0)
    return np.frombuffer(binary, dtype, a["count"] * width, start).reshape(a["count"], width)


def walking_pair(frames=12, seed=0, noise_px=0.0):
    """A poses file of a video: person a walks right 15 px a frame, person b stands, each frame's list shuffled;
    noise_px: a Gaussian jitter on every coordinate."""
    rng = np.random.default_rng(seed)
    images = []
    for f in range(frames):
        people = [("a", POSE19 - POSE19[ROOT] + [300 + 15 * f, 300]), ("b", (POSE19 - POSE19[ROOT]) * 0.8 + [900, 320])]
        people = [(who, xy + rng.normal(0, noise_px, xy.shape)) for who, xy in people]
        people = [people[k] for k in rng.permutation(2)]
        images.append({"name": f"f{f:03d}.jpg", "width": 1280, "height": 720,
                       "people": [{"keypoints": [[float(x), float(y), 1.0] for x, y in xy]} for _, xy in people]})
        images[-1]["truth"] = [who for who, _ in people]
    return images


def write_poses(path, images, **keys):
    doc = {"layout": "mug19", **keys, "images": [{k: v for k, v in im.items() if k != "truth"} for im in images]}
    path.write_text(json.dumps(doc))


def test_mesh_animation_reads_back(assets):
    rng = np.random.default_rng(0)
    t = 5
    coarse = np.stack([assets.template_vertices[0] + rng.normal(0, 0.01, (assets.num_coarse, 3)) for _ in range(t)])
    roots = np.stack([[0.1 * i, 0.2, 4.0] for i in range(t)])
    times = np.array([0.0, 1, 2, 4, 5]) / 30  # a gap: frame 3 unseen
    data = export_mesh_animation(TrackAnimation("track_07", times, roots, coarse.astype(np.float32),
                                                assets.coarse_faces))
    scene = trimesh.load(trimesh.util.wrap_as_stream(data), file_type="glb", process=False)
    assert len(scene.geometry) == t
    doc, binary = glb_json(data)
    assert doc["nodes"][0]["name"] == "track_07" and doc["nodes"][0]["children"] == [1, 2, 3, 4, 5]
    flip = np.array([1.0, -1.0, -1.0])  # glTF's axes
    for i in range(t):  # each keyframe's mesh is that frame's coarse mesh, root-relative
        mesh = doc["meshes"][doc["nodes"][i + 1]["mesh"]]["primitives"][0]
        np.testing.assert_allclose(read_accessor(doc, binary, mesh["attributes"]["POSITION"]), coarse[i] * flip,
                                   atol=1e-6)
        np.testing.assert_array_equal(read_accessor(doc, binary, mesh["indices"]).reshape(-1, 3), assets.coarse_faces)
    anim = doc["animations"][0]
    root = anim["samplers"][anim["channels"][0]["sampler"]]
    assert anim["channels"][0]["target"] == {"node": 0, "path": "translation"}
    np.testing.assert_allclose(read_accessor(doc, binary, root["input"])[:, 0], times, atol=1e-7)
    np.testing.assert_allclose(read_accessor(doc, binary, root["output"]), roots * flip, atol=1e-6)
    # node i+1 is shown (scale 1) from times[i] until times[i+1], hidden before and after
    for ch in anim["channels"][1:]:
        i = ch["target"]["node"] - 1
        s = anim["samplers"][ch["sampler"]]
        assert s["interpolation"] == "STEP" and ch["target"]["path"] == "scale"
        ts = read_accessor(doc, binary, s["input"])[:, 0]
        vs = read_accessor(doc, binary, s["output"])[:, 0]
        shown = ts[vs == 1.0]
        assert shown[0] == pytest.approx(times[i]) and list(vs) == ([1, 0] if i == 0 else [0, 1] if i == t - 1 else
                                                                     [0, 1, 0])
        a = doc["accessors"][s["input"]]
        assert a["min"][0] == pytest.approx(ts.min()) and a["max"][0] == pytest.approx(ts.max())


def _roots(out, frames):
    roots: dict = {}
    for f in range(frames):
        for p in json.loads((out / "frames" / f"f{f:03d}" / "result.json").read_text())["people"]:
            roots.setdefault(p["track"], []).append(p["root_cam"])
    return {k: np.array(v) for k, v in roots.items()}


def test_poses_file_of_frames_tracks_and_writes_everything(tmp_path):
    images = walking_pair(noise_px=4.0)
    poses = tmp_path / "walk.json"
    write_poses(poses, images, video=True, fps=25)
    out = tmp_path / "out"
    r = run("infer", "--poses", poses, "--out", out)
    assert r.exit_code == 0, r.output
    assert "12 frames: 12 done" in r.output and "2 tracks" in r.output
    tracks = json.loads((out / "tracks.json").read_text())
    assert tracks["fps"] == 25 and tracks["fps_source"] == "poses file" and tracks["smoothed"] is True
    assert [t["seen"] for t in tracks["tracks"]] == [12, 12]
    ids: dict = {}
    for f, im in enumerate(images):
        res = json.loads((out / "frames" / f"f{f:03d}" / "result.json").read_text())
        assert res["video"]["frame"] == f and res["video"]["time_s"] == pytest.approx(f / 25)
        assert sorted(p for p in (out / "frames" / f"f{f:03d}").iterdir()) == [out / "frames" / f"f{f:03d}" /
                                                                               "result.json"]  # no meshes by default
        for who, person in zip(im["truth"], res["people"]):
            ids.setdefault(who, set()).add(person["track"])
    assert len(ids["a"]) == 1 and len(ids["b"]) == 1 and ids["a"] != ids["b"]
    for t in tracks["tracks"]:
        scene = trimesh.load(out / t["animation"], process=False)
        assert len(scene.geometry) == 12
        assert 1.0 < t["height_m"] < 2.3
    # the walker's root moves right all along (smoothed, not frozen)
    roots = _roots(out, 12)
    walker = next(iter(ids["a"]))
    assert (np.diff(roots[walker][:, 0]) > 0).all()
    # a second run finds the clip done; --no-smooth keeps the per-frame reconstructions
    assert "12 frames skipped" in run("infer", "--poses", poses, "--out", out).output
    r = run("infer", "--poses", poses, "--out", tmp_path / "raw", "--no-smooth", "--format", "obj", "--video")
    assert r.exit_code == 0, r.output
    assert json.loads((tmp_path / "raw" / "tracks.json").read_text())["smoothed"] is False
    mesh = trimesh.load(tmp_path / "raw" / "frames" / "f000" / "person_00.obj", process=False)
    assert mesh.vertices.shape == (13718, 3)  # per-frame mesh files hold the full mesh
    # the 2D jitter (4 px) shakes the per-frame roots; smoothing takes most of it out
    raw = _roots(tmp_path / "raw", 12)

    def jitter(r):
        return np.linalg.norm(r[2:] - 2 * r[1:-1] + r[:-2], axis=1).mean()

    for tid in roots:
        assert jitter(roots[tid]) < 0.5 * jitter(raw[tid]), tid


def test_poses_file_needs_video_flag_or_key(tmp_path):
    poses = tmp_path / "walk.json"
    write_poses(poses, walking_pair(3))
    r = run("infer", "--poses", poses, "--out", tmp_path / "photos")
    assert r.exit_code == 0 and not (tmp_path / "photos" / "tracks.json").exists()  # photos, as before
    r = run("infer", "--poses", poses, "--out", tmp_path / "video", "--video", "--fps", "10")
    assert r.exit_code == 0 and json.loads((tmp_path / "video" / "tracks.json").read_text())["fps"] == 10


def _tiny_clip(path, frames=6, size=(96, 64)):
    import cv2

    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 24.0, size)
    for f in range(frames):
        img = np.full((size[1], size[0], 3), 200, np.uint8)
        cv2.circle(img, (10 + 12 * f, 32), 8, (0, 0, 255), -1)
        vw.write(img)
    vw.release()


def test_tiny_mp4_end_to_end(tmp_path):
    clip = tmp_path / "tiny.mp4"
    _tiny_clip(clip)
    out = tmp_path / "out"
    r = run("infer", clip, "--out", out, "--preview")
    assert r.exit_code == 0, r.output
    assert "6 frames: 6 done" in r.output
    tracks = json.loads((out / "tracks.json").read_text())
    assert tracks["fps"] == pytest.approx(24.0) and tracks["fps_source"] == "clip"
    assert (tracks["width"], tracks["height"], tracks["frames"]) == (96, 64, 6)
    assert sorted(p.name for p in (out / "frames").iterdir()) == [f"{i:06d}" for i in range(6)]
    res = json.loads((out / "frames" / "000005" / "result.json").read_text())
    assert res["image"]["width"] == 96 and res["video"]["frame"] == 5
    import cv2

    cap = cv2.VideoCapture(str(out / "preview.mp4"))
    assert cap.get(cv2.CAP_PROP_FRAME_COUNT) == 6 and cap.get(cv2.CAP_PROP_FRAME_WIDTH) == 96
    cap.release()
    assert not [p for p in out.rglob(".mug-tmp*")]


def test_frames_folder_bad_frame_fails_alone_and_resume(tmp_path, monkeypatch):
    import cv2

    from mugcli import stage2d

    frames = tmp_path / "frames"
    frames.mkdir()
    for f in range(6):
        img = np.full((64, 96, 3), 180, np.uint8)
        cv2.circle(img, (10 + 12 * f, 32), 8, (0, 0, 255), -1)
        cv2.imwrite(str(frames / f"img_{f:02d}.png"), img)
    good = (frames / "img_03.png").read_bytes()
    (frames / "img_03.png").write_bytes(good[: len(good) // 2])  # cut short: cannot be decoded
    calls = []
    real = stage2d.Stage2D.__call__
    monkeypatch.setattr(stage2d.Stage2D, "__call__", lambda self, image: calls.append(1) or real(self, image))
    out = tmp_path / "out"
    r = run("infer", frames, "--video", "--out", out, "--fps", "12")
    assert r.exit_code == 1 and "img_03.png" in r.output and "Traceback" not in r.output
    assert "6 frames: 5 done, 1 failed" in r.output and len(calls) == 5
    failures = [json.loads(line) for line in (out / "failures.jsonl").read_text().splitlines()]
    assert [f["input"] for f in failures] == ["img_03.png"]
    assert sorted(p.name for p in (out / "frames").iterdir()) == ["img_00", "img_01", "img_02", "img_04", "img_05"]
    first = (out / "frames" / "img_05" / "result.json").read_bytes()
    # an interrupted run: the last frames' 2D lost (a torn line), nothing else written yet
    lines = (out / "poses_2d.jsonl").read_text().splitlines()
    assert len(lines) == 6  # the header and 5 frames
    (out / "poses_2d.jsonl").write_text("\n".join(lines[:4]) + "\n" + lines[4][:30])
    (out / "tracks.json").unlink()
    calls.clear()
    r = run("infer", frames, "--video", "--out", out, "--fps", "12")
    assert "3 of them resumed" in r.output and len(calls) == 2  # the 2D stage ran on the 2 lost frames only
    assert (out / "frames" / "img_05" / "result.json").read_bytes() == first  # the same results
    assert len((out / "poses_2d.jsonl").read_text().splitlines()) == 6


@pytest.mark.slow
@pytest.mark.skipif(not CLIP.is_file(), reason="../shared/data/video is absent")
def test_real_clip_people_tracked(tmp_path):
    out = tmp_path / "out"
    r = run("infer", CLIP, "--out", out, "--preview")
    assert r.exit_code == 0, r.output
    tracks = json.loads((out / "tracks.json").read_text())
    assert tracks["frames"] == 5 and (tracks["width"], tracks["height"]) == (1280, 720)
    steady = [t for t in tracks["tracks"] if t["seen"] >= 4]
    assert len(steady) >= 2  # the two players in every frame keep their IDs
    for t in steady:
        assert 1.2 < t["height_m"] < 2.2
        assert len(trimesh.load(out / t["animation"], process=False).geometry) == t["seen"]
    assert (out / "preview.mp4").stat().st_size > 10_000


def test_a_file_that_is_no_video_is_one_error_line(tmp_path):
    (tmp_path / "clip.mp4").write_bytes(b"not a video at all")
    r = run("infer", tmp_path / "clip.mp4", "--out", tmp_path / "out")
    lines = r.output.strip().splitlines()
    assert r.exit_code == 1 and len(lines) == 1 and lines[0].startswith("error:")
    assert "cannot open as a video" in lines[0]
    r = run("infer", tmp_path / "clip.mp4", tmp_path / "clip.mp4", "--video", "--out", tmp_path / "out")
    assert r.exit_code == 2


def test_a_clip_frame_that_cannot_be_decoded_fails_alone(tmp_path):
    import cv2

    clip = tmp_path / "clip.avi"
    vw = cv2.VideoWriter(str(clip), cv2.VideoWriter_fourcc(*"MJPG"), 24.0, (96, 64))  # a JPEG a frame
    for f in range(6):
        img = np.full((64, 96, 3), 200, np.uint8)
        cv2.circle(img, (10 + 12 * f, 32), 8, (0, 0, 255), -1)
        vw.write(img)
    vw.release()
    data = bytearray(clip.read_bytes())
    soi = [i for i in range(len(data) - 1) if data[i] == 0xFF and data[i + 1] == 0xD8]
    assert len(soi) == 6
    data[soi[3]:soi[4] - 8] = bytes(soi[4] - 8 - soi[3])  # frame 3's JPEG zeroed: the decoder gives nothing for it
    clip.write_bytes(bytes(data))
    out = tmp_path / "out"
    r = run("infer", clip, "--out", out)
    assert r.exit_code == 1 and "clip.avi frame 3: cannot decode" in r.output and "Traceback" not in r.output
    assert "6 frames: 5 done, 1 failed" in r.output
    assert sorted(p.name for p in (out / "frames").iterdir()) == ["000000", "000001", "000002", "000004", "000005"]
    assert json.loads((out / "frames" / "000004" / "result.json").read_text())["video"]["frame"] == 4
    assert [json.loads(x)["input"] for x in (out / "failures.jsonl").read_text().splitlines()] == ["000003"]


def test_rig_writes_a_skinned_animation_and_a_bvh_per_track(tmp_path, assets):
    """--rig on a video: per track NAME_rig.glb (skinned, one keyframe per frame from its first to its last, the
    posed joints on each frame's smoothed joints of result.json within 3 cm) and NAME.bvh (as many frames, read back
    by train/bvh.py); a frame a person is missing from holds their last seen pose. The Khronos validator, where
    installed, finds no errors."""
    from mugcli.train.bvh import parse_bvh
    from tests.rig_helpers import glb_skinned_vertices, read_glb, validate_glb

    images = walking_pair(frames=6)
    del images[3]["people"][images[3]["truth"].index("b")]  # b is missed in frame 3
    images[3]["truth"].remove("b")
    poses = tmp_path / "walk.json"
    write_poses(poses, images, video=True, fps=25)
    out = tmp_path / "out"
    r = run("infer", "--poses", poses, "--out", out, "--rig")
    assert r.exit_code == 0, r.output
    tracks = json.loads((out / "tracks.json").read_text())["tracks"]
    assert sorted(t["seen"] for t in tracks) == [5, 6] and all(t["rig_frames"] == 6 for t in tracks)
    gl = np.diag([1.0, -1.0, -1.0])
    for t in tracks:
        assert t["rig_fit_mm"]["vertex_median"] < 15
        doc, bins = read_glb((out / t["rig"]).read_bytes())
        assert len(doc["animations"]) == 1 and len(doc["cameras"]) == 1
        seen = {f: i for i, f in enumerate(t["frames"])}
        last = None
        for f in range(6):
            last = f if f in seen else last
            res = json.loads((out / "frames" / f"f{last:03d}" / "result.json").read_text())
            want = np.array(next(p for p in res["people"] if p["track"] == t["id"])["joints_3d_cam"]) @ gl.T
            got = assets.regressor @ glb_skinned_vertices(doc, bins, 0, frame=f)
            assert np.median(np.linalg.norm(got - want, axis=1)) < 0.03, (t["id"], f)
        bvh = parse_bvh((out / t["bvh"]).read_text())
        assert len(bvh.motion) == 6
        report = validate_glb((out / t["rig"]).read_bytes())
        if report is not None:
            assert (report["errors"], report["warnings"]) == (0, 0), report
