"""2D people of one image + its camera -> camera-space meshes (Reconstructor).

The chain after the 2D stage: scene graph (graph/) -> MUG network (runtime.MugSession) -> depth and
back-projection (camera.py) -> optional alignment toward the 2D (align.py, --align) -> upsampled full meshes
(body.py). Reconstructor holds the loaded network and body
assets; the poses-JSON mode enters at `reconstruct` with Keypoints2D it read from a file. Writing files is
export.py's; running many images is app.py's.
Frames: camera (OpenCV axes, metres) for everything 3D; image pixels for everything 2D.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .align import PLACE_MIN_SCORE, align, legs_hidden_in_frame, place, sit
from .body import DEFAULT_ASSETS, BodyAssets, load_body_assets
from .camera import Camera, measure_to_depth, place_roots
from .constants import EPSILON_PX, MIN_JOINT_SCORE
from .errors import MugError
from .graph.features import MIN_PRESENT_JOINTS, build_scene_graph
from .joints import ROOT, is_centre_layout
from .keypoints import Keypoints2D
from .runtime import DEFAULT_MODEL, DEFAULT_THREADS, MugSession

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class PersonMesh:
    """One reconstructed person. vertices: (V, 3) float32 m, camera frame; joints: (J, 3) float32 m,
    camera frame (the joint regressor applied to the mesh); root: (3,) float64 m; depth_measure: D~;
    xy: (J, 2) px and score: (J,) the 2D input; person_score: 0..1; box_xyxy: (4,) px or NaN;
    body: rig.BodyParams (Anny's pose and shape fitted to the mesh) with Reconstructor(rig=True), else None."""

    vertices: np.ndarray
    joints: np.ndarray
    root: np.ndarray
    depth_measure: float
    xy: np.ndarray
    score: np.ndarray
    person_score: float
    box_xyxy: np.ndarray
    scale: float = 1.0  # the uniform body scale the placement (align.place) gave the network's body
    seen: np.ndarray | None = None  # (J,) bool: joints seen in the 2D (score >= PLACE_MIN_SCORE); else inferred
    seated: bool = False  # its hidden legs were posed seated (align.sit)
    body: object = None
    layout_joints: np.ndarray | None = None  # (K, 3) float32 m, camera frame: the joints of the input's layout


@dataclass(frozen=True)
class SceneResult:
    """All people of one image, in the order of the input (not sorted by depth)."""

    name: str
    camera: Camera
    people: list
    dropped: int  # people given but left out: fewer than MIN_PRESENT_JOINTS confident joints
    trained: bool
    step: int
    align_steps: int = 0  # alignment steps toward the 2D (align.py) the meshes had; 0: the network's meshes
    duplicates: int = 0  # people the 2D stage found twice (or built of another's joints) and left out
    over_max: int = 0  # people beyond --max-people the 2D stage left out (the lowest scored)
    placed: bool = False  # roots and body scales solved against the seen joints (align.place)
    face_joint: np.ndarray | None = None  # (F,) the joint each full-mesh face follows (the preview's inferred parts)
    layout: str | None = None  # the input's keypoint layout (joints.LAYOUTS) of PersonMesh.layout_joints; None: none

    @property
    def found(self) -> int:
        """People the 2D stage found: those reconstructed and every one left out."""
        return len(self.people) + self.dropped + self.duplicates + self.over_max


def solve_people(out, graph, xy: np.ndarray, score: np.ndarray, camera: Camera, assets: BodyAssets,
                 place_people: bool = True, sit_people: bool = True, align_steps: int = 0):
    """The network's output for one image (runtime.MugOutput; graph: its SceneGraph) -> each person's root-relative
    coarse mesh (N, Vc, 3) and joints (N, J, 3), roots (N, 3) m camera frame, body scales (N,) and seated flags (N,):
    the roots from the network's depths (camera.place_roots); hidden legs of a body seen to sit posed seated
    (align.sit); the roots and body scales solved against the seen 2D joints xy (N, J, 2), score (N, J)
    (align.place); align_steps alignment steps toward the 2D (align.align). What `mug infer` and `mug eval` do."""
    depth = measure_to_depth(out.depth_measure, camera.long_edge, camera.focal)
    # (N, J, 3) the joint regressor on the full mesh, computed on the coarse one (regressor_coarse = regressor @ U,
    # the same joints to float rounding, 30x less work and no BLAS threads fighting the sessions for the cores)
    coarse = out.vertices
    rel_joints = np.einsum("jc,ncd->njd", assets.regressor_coarse, coarse)
    roots = place_roots(graph.xy_px[:, ROOT], graph.xy_px, graph.present, rel_joints, depth,
                        graph.present[:, ROOT], camera)
    n = len(coarse)
    seated = legs_hidden_in_frame(xy, score, camera.height) if sit_people else np.zeros(n, bool)
    if seated.any():  # legs hidden inside the frame (a table, a desk): they sit
        coarse, rel_joints = sit(coarse, rel_joints, seated, assets.nearest_joints)
        rel_joints = np.einsum("jc,ncd->njd", assets.regressor_coarse, coarse)
    if place_people:  # the root (and so the size on screen) against the seen joints, the network's depth a prior
        roots, scale = place(rel_joints, roots, xy, score, camera)
        coarse = coarse * scale[:, None, None].astype(coarse.dtype)
        rel_joints = rel_joints * scale[:, None, None]
    else:
        scale = np.ones(n)
    if align_steps > 0:  # the weights mug eval measures (train/evaluate.py): the joints given, not scores
        coarse, roots = align(coarse, rel_joints, roots, graph.xy_px, graph.present.astype(np.float32), camera,
                              assets.nearest_joints, align_steps)
        rel_joints = np.einsum("jc,ncd->njd", assets.regressor_coarse, coarse)
    return coarse, rel_joints, roots, scale, seated


def predict_scene(net: MugSession, graph, camera: Camera, assets: BodyAssets, align_steps: int = 0,
                  place_people: bool = True):
    """mug eval's path through mug infer's steps (solve_people) for a scene graph whose joints are given (their
    scores: present 1, absent 0) -> (the network's output with the vertices mug infer writes, root-relative; roots
    (N, 3); joints (N, J, 3) root-relative)."""
    from dataclasses import replace

    out = net(graph)
    coarse, joints, root, _, _ = solve_people(out, graph, graph.xy_px, graph.present.astype(np.float32), camera,
                                              assets, place_people, True, align_steps)
    return replace(out, vertices=coarse), root, joints


class Reconstructor:
    """2D people of one image + its camera -> SceneResult."""

    def __init__(self, model: str | Path = DEFAULT_MODEL, assets: str | Path = DEFAULT_ASSETS,
                 epsilon_px: float = EPSILON_PX, inter: str = "full", threads: int = DEFAULT_THREADS,
                 align_steps: int = 0, place: bool = True, rig: bool = False):
        self.assets: BodyAssets = load_body_assets(assets)
        self.rig = rig  # also fit Anny's pose and shape to each mesh (rig.py): PersonMesh.body
        self.net = MugSession(model, assets, threads)
        self.epsilon_px, self.inter, self.align_steps = epsilon_px, inter, align_steps
        self.place = place  # solve each root and body scale against the seen 2D joints (align.place)
        self.sit = True  # hidden legs of a body seen to sit are posed seated (align.sit, legs_hidden_in_frame)
        a = self.assets  # each full-mesh face's joint: its first vertex's main coarse vertex's nearest joint
        main = a.upsample_indices[np.arange(len(a.upsample_indices)), np.argmax(a.upsample_weights, 1)]
        self.face_joint = a.nearest_joints[main, 0][a.faces[:, 0]]
        self._layout_regs: dict = {}

    def layout_regressor(self, layout: str) -> np.ndarray:
        """(K, Vc) the joints of `layout` from the coarse mesh (body.JointCentres.layout_regressor), cached."""
        if layout not in self._layout_regs:
            from .body import load_joint_centres

            self._layout_regs[layout] = load_joint_centres().layout_regressor(layout, self.assets)
        return self._layout_regs[layout]

    def reconstruct(self, name: str, keypoints: Keypoints2D, camera: Camera, layout: str | None = None,
                    exact_2d: bool = False) -> SceneResult:
        """layout: the keypoints' layout as given (joints.LAYOUTS; None: our own): mocap-style layouts are read as
        joint centres (graph/features.py (i)), and each person's joints in that layout are in the result.
        exact_2d: the keypoints are exact (ground truth, annotations, projected mocap), not a 2D detector's: a
        network that reads feature (j) is told so (graph/features.py); others ignore it."""
        scene = self._prepare(name, keypoints, camera, layout, exact_2d)
        return self._finish(scene, self.net(scene[3]))

    def reconstruct_many(self, scenes: list[tuple]) -> list:
        """[(name, keypoints, camera, layout[, exact_2d]), ...] of several images -> each one's SceneResult, or the
        exception that failed it (that image alone): the MUG network's calls shared among them (MugSession.run_many),
        each result what reconstruct gives to float rounding."""
        out: list = [None] * len(scenes)
        ready = []
        for i, sc in enumerate(scenes):
            try:
                ready.append((i, self._prepare(*sc)))
            except Exception as exc:  # noqa: BLE001 - this image's failure alone
                out[i] = exc
        try:
            nets = self.net.run_many([p[3] for _, p in ready])
        except Exception:  # noqa: BLE001 - one image's input failing the shared call: each on its own
            nets = [None] * len(ready)
        for (i, prepared), net in zip(ready, nets):
            try:
                out[i] = self._finish(prepared, net if net is not None else self.net(prepared[3]))
            except Exception as exc:  # noqa: BLE001
                out[i] = exc
        return out

    def _prepare(self, name: str, keypoints: Keypoints2D, camera: Camera, layout: str | None, exact_2d: bool = False):
        """The people kept (enough confident joints) and their scene graph: what the network reads."""
        keep = (keypoints.score >= MIN_JOINT_SCORE).sum(1) >= MIN_PRESENT_JOINTS
        if (~keep).any():
            log.warning("%s: %d people with fewer than %d confident joints left out", name, int((~keep).sum()),
                        MIN_PRESENT_JOINTS)
        kp = Keypoints2D(keypoints.xy[keep], keypoints.score[keep], keypoints.person_score[keep],
                         keypoints.box_xyxy[keep])
        graph = build_scene_graph(kp.xy, kp.score, camera.width, camera.height, self.assets, self.epsilon_px,
                                  self.inter, self.net.whole_pose, camera=camera,
                                  centre=is_centre_layout(layout) and self.net.reads_joint_kind,
                                  mesh=self.net.reads_mesh, exact=exact_2d and self.net.reads_exact)
        return name, keypoints, camera, graph, kp, keep, layout

    def _finish(self, prepared: tuple, out) -> SceneResult:
        """The network's output for a prepared image -> its SceneResult (placement, meshes, rig)."""
        name, keypoints, camera, graph, kp, keep, layout = prepared
        coarse, rel_joints, roots, scale, seated = solve_people(out, graph, kp.xy, kp.score, camera, self.assets,
                                                                self.place, self.sit, self.align_steps)
        full = self.assets.upsample(coarse)  # (N, V, 3) root-relative
        own = None if layout is None else np.einsum("kc,ncd->nkd", self.layout_regressor(layout), coarse)
        people = []
        for n in range(kp.num_people):
            verts = (full[n] + roots[n]).astype(np.float32)
            people.append(PersonMesh(verts, (rel_joints[n] + roots[n]).astype(np.float32), roots[n],
                                     float(out.depth_measure[n]), kp.xy[n], kp.score[n], float(kp.person_score[n]),
                                     kp.box_xyxy[n], float(scale[n]), kp.score[n] >= PLACE_MIN_SCORE,
                                     bool(seated[n]),
                                     layout_joints=None if own is None else (own[n] + roots[n]).astype(np.float32)))
        if self.rig:
            from .rig_fit import fit_people

            people = fit_people(people, self.assets)
        result = SceneResult(name, camera, people, int((~keep).sum()), self.net.trained, self.net.step,
                             self.align_steps, int(getattr(keypoints, "duplicates", 0)),
                             int(getattr(keypoints, "over_max", 0)), self.place, self.face_joint, layout)
        self.check_finite(result)
        return result

    def check_finite(self, result: "SceneResult") -> None:
        """Every number of a result finite, or MugError naming the image (extreme cameras or coordinates can
        overflow float32 even when each input is finite)."""
        for p in result.people:
            if not (np.isfinite(p.vertices).all() and np.isfinite(p.root).all() and np.isfinite(p.joints).all()):
                raise MugError(f"{result.name}: the reconstruction is not finite (extreme camera or coordinates); "
                               "check the image's intrinsics and keypoints")
