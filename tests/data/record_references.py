"""Record the shipped models' outputs on fixed inputs (run again after re-converting a model).

    .venv/bin/python tests/data/record_references.py            # all
    .venv/bin/python -c "from tests.data.record_references import record_example; record_example()"  # MUG only
"""
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[1]))

from mugcli.detect import SSDLITE_PATH, Detector  # noqa: E402
from mugcli.multipose import MULTIPOSE_PATH, MultiPoseEstimator  # noqa: E402
from mugcli.pose2d import LANDMARK_PATH, PoseEstimator  # noqa: E402
from mugcli.runtime import create_session  # noqa: E402
from tests.test_detect import make_detector_input  # noqa: E402
from tests.test_pose2d import make_landmark_input, make_multipose_input  # noqa: E402


def main() -> None:
    det = Detector(SSDLITE_PATH, threads=1)
    enc, logits = det.session.run(["box_encodings", "class_logits"], {"image": make_detector_input()})
    index = np.argsort(-logits[0, :, 1])[:20]
    np.savez_compressed(HERE / "ssdlite_reference.npz", index=index, class_logits=logits[0, index],
                        box_encodings=enc[0, index])
    est = PoseEstimator(LANDMARK_PATH, threads=1)
    lm, flag, heat = est.session.run(["landmarks", "pose_flag", "heatmap"], {"image": make_landmark_input()})
    np.savez_compressed(HERE / "landmark_reference.npz", landmarks=lm[0], pose_flag=flag[0],
                        heatmap_mean=heat[0].mean(axis=(0, 1)))
    bp = create_session(SSDLITE_PATH.parent / "pose_detection.onnx", threads=1)
    x = make_detector_input()[:, 38:262, 38:262]
    boxes, scores = bp.run(["box_regressors", "scores"], {"image": x})
    index = np.argsort(-scores[0, :, 0])[:20]
    np.savez_compressed(HERE / "pose_detection_reference.npz", index=index, scores=scores[0, index, 0],
                        box_regressors=boxes[0, index])
    mp = MultiPoseEstimator(MULTIPOSE_PATH, threads=1)
    rows = mp.session.run(None, {mp.input_name: make_multipose_input()})[0][0]
    np.savez_compressed(HERE / "multipose_reference.npz", rows=rows)
    record_example()


def record_example() -> None:
    """The shipped MUG network on examples/three_people.json (tests/test_layout.py; again after shipping a network)."""
    import json

    import mugcli
    from mugcli.poses import load_poses

    entry = load_poses(HERE.parents[1] / "examples" / "three_people.json")[0]
    scene = mugcli.reconstruct_poses(entry.keypoints.xy, entry.keypoints.score, entry.width, entry.height,
                                     layout="mug19", intrinsics=entry.intrinsics, name=entry.name)

    def r(a, d=4):
        return np.round(np.asarray(a, np.float64), d).tolist()
    ref = {"roots": r([p.root for p in scene.people]), "depth_measure": r([p.depth_measure for p in scene.people], 6),
           "joints": r([p.joints for p in scene.people]),
           "vertices": [{"n": len(p.vertices), "first": r(p.vertices[:5]), "mean": r(p.vertices.mean(0))}
                        for p in scene.people]}
    (HERE / "example_reference.json").write_text(json.dumps(ref, indent=1) + "\n")


if __name__ == "__main__":
    main()
