import numpy as np
import pytest

from mugcli.joints import coco17_to_19
from mugcli.motion import steady_size
from mugcli.track import Detection, OneEuro, Tracker, one_euro, smooth_track

# A standing person's COCO-17 joints, px, pelvis near (320, 260): 340 px tall.
POSE17 = np.array([[320, 100], [328, 92], [312, 92], [338, 96], [302, 96], [350, 140], [290, 140], [362, 200],
                   [278, 200], [368, 255], [272, 255], [340, 260], [300, 260], [342, 350], [298, 350], [344, 440],
                   [296, 440]], np.float64)
POSE19 = coco17_to_19(POSE17[None].astype(np.float32), np.ones((1, 17), np.float32))[0][0]


def person(x_px, scale=1.0, y_px=0.0, depth=None):
    """The pose scaled about its pelvis and moved so that the pelvis is at (x_px, 270 + y_px)."""
    xy = (POSE19 - POSE19[17]) * scale + [x_px, 270.0 + y_px]
    root = None if depth is None else np.array([(x_px - 640) * depth / 1000.0, 0.2, depth])
    return Detection(xy.astype(np.float32), np.ones(19, np.float32), root)


def run(tracker, frames, seed=0, ignore=()):
    """frames: [[(true id, Detection), ...], ...]; people shuffled in every frame. -> {true id: set of track IDs},
    leaving out the frames in `ignore` (where two people are the same detection, who is who is undefined)."""
    rng = np.random.default_rng(seed)
    seen: dict = {}
    for f, people in enumerate(frames):
        if not people:
            tracker.update(f, [])
            continue
        order = rng.permutation(len(people))
        ids = tracker.update(f, [people[k][1] for k in order])
        for k, tid in zip(order, ids if f not in ignore else []):
            seen.setdefault(people[k][0], set()).add(tid)
    return seen


def test_two_people_crossing_keep_their_ids():
    # A walks right, B walks left, 24 px a frame, the same pose and size at the same height: in frame 12 they are one
    # in 2D, and only the motion tells who is who after it
    frames = [[("a", person(100 + 24 * f)), ("b", person(676 - 24 * f))] for f in range(25)]
    for seed in range(6):
        seen = run(Tracker(), frames, seed, ignore={12})
        assert all(len(v) == 1 for v in seen.values()) and seen["a"] != seen["b"], seed


def test_people_overlapping_in_2d_are_told_apart_by_depth():
    # a child 3 m away and an adult 6 m away meet, stand on one spot in 2D for 6 frames (the same 2D joints), then go
    # back where they came from: neither the 2D nor the motion tells them apart, the roots do
    def at(f):
        return 100 + 30 * min(f, 10) - 30 * max(f - 15, 0)

    frames = [[("near", person(at(f), depth=3.0)), ("far", person(800 - at(f), depth=6.0))] for f in range(26)]
    for f in range(10, 16):
        assert np.allclose(frames[f][0][1].xy, frames[f][1][1].xy)
    for seed in range(6):
        seen = run(Tracker(), frames, seed)
        assert all(len(v) == 1 for v in seen.values()) and seen["near"] != seen["far"], seed


def test_short_occlusion_keeps_the_id_a_long_one_does_not():
    # A walks behind something for 8 frames (absent), then reappears where it walked on to; B stands still
    frames = []
    for f in range(30):
        people = [("b", person(900))]
        if not 10 <= f < 18:
            people.append(("a", person(100 + 10 * f)))
        frames.append(people)
    seen = run(Tracker(max_gap=30), frames)
    assert seen["a"] != seen["b"] and len(seen["a"]) == 1 and len(seen["b"]) == 1
    seen = run(Tracker(max_gap=5), frames)  # gone longer than max_gap: a new track
    assert len(seen["a"]) == 2 and len(seen["b"]) == 1


def test_a_newcomer_gets_a_new_id_and_far_jumps_are_not_matched():
    t = Tracker()
    assert t.update(0, [person(200)]) == [0]
    assert t.update(1, [person(205), person(900)]) == [0, 1]
    assert t.update(2, [person(1600)]) == [2]  # 700 px away in one frame: nobody's


def test_one_euro_on_known_signals():
    t = np.arange(200) / 30.0
    np.testing.assert_allclose(one_euro(np.full(200, 3.5), t), 3.5, atol=1e-12)  # a constant passes unchanged
    # a ramp x = v t: with beta = 0 the causal filter is an EMA with alpha = 1 / (1 + tau / dt), whose steady lag is
    # v dt (1 - alpha) / alpha = v tau; the two-pass filter has none
    f = OneEuro(min_cutoff=1.0, beta=0.0)
    tau = 1.0 / (2 * np.pi * f.min_cutoff)
    ramp = 2.0 * t
    assert one_euro(ramp, t, f)[-1] == pytest.approx(ramp[-1] - 2.0 * tau, abs=1e-3)
    np.testing.assert_allclose(smooth_track(ramp, t, f)[40:-40], ramp[40:-40], atol=1e-3)
    # speed raises the cut-off: with beta the causal lag on the same ramp is smaller
    assert ramp[-1] - one_euro(ramp, t, OneEuro(1.0, 2.0))[-1] < 0.5 * (ramp[-1] - one_euro(ramp, t, f)[-1])
    # noise (0.1) on a 0.3 Hz sine: the two-pass filter removes more than half of it and keeps the sine (measured
    # 0.041), where the causal one lags it (0.107)
    rng = np.random.default_rng(0)
    clean = np.sin(2 * np.pi * 0.3 * t)
    noisy = clean + rng.normal(0, 0.1, len(t))
    f = OneEuro(1.0, 0.3)
    rms = [np.sqrt(((g(noisy, t, f) - clean)[10:-10] ** 2).mean()) for g in (smooth_track, one_euro)]
    assert rms[0] < 0.05 and rms[0] < 0.5 * rms[1]
    # gaps: times need not be evenly spaced, but they must increase
    with pytest.raises(ValueError):
        one_euro(np.zeros(3), np.array([0.0, 0.1, 0.1]))


def test_steady_size_gives_one_skeleton_length(assets):
    rng = np.random.default_rng(1)
    base = assets.template_vertices[0]
    coarse = np.stack([base * s for s in (1.0, 1.1, 0.9, 1.05)]) + rng.normal(0, 1e-4, (4, *base.shape))
    scaled, factor = steady_size(coarse.astype(np.float32), assets.regressor_coarse)
    size = np.abs(scaled).reshape(4, -1).max(1)
    np.testing.assert_allclose(size, size[0], rtol=2e-3)
    np.testing.assert_allclose(factor * [1.0, 1.1, 0.9, 1.05], np.median([1.0, 1.1, 0.9, 1.05]), rtol=2e-3)
