"""Body assets: what inference needs of the Anny body model, loaded from one small file.

Frame: camera axes (OpenCV: x right, y down, z forward), metres. Template bodies face the camera
and are root-relative (pelvis at the origin). Anny's own frame is Z up, subject facing -Y, subject's
left +X; ANNY_TO_CAM maps it to ours (a body standing upright, facing the camera).

Built by tools/build_body_assets.py (needs the train extra); loading needs only numpy.
"""
from __future__ import annotations

import io
import zipfile
from dataclasses import dataclass
from functools import cached_property, lru_cache
from pathlib import Path

import numpy as np

from .errors import MugError
from .joints import (
    CENTRE_NAMES,
    COCO17_NAMES,
    JOINT_INDEX,
    JOINT_NAMES,
    LAYOUTS,
    NUM_JOINTS,
    SURFACE_ALIASES,
    SURFACE_EXTRA_NAMES,
    is_centre_layout,
)
from .models import BODY_ASSETS, JOINT_CENTRES, verified

DEFAULT_ASSETS = BODY_ASSETS

# Anny (x = subject's left, y = behind, z = up) -> camera (x right, y down, z forward): cam = R @ anny.
ANNY_TO_CAM = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


@dataclass(frozen=True)
class BodyAssets:
    """faces: (F, 3) int64 full-mesh triangles over V = 13,718 vertices;
    coarse_index: (Vc,) int64, the full-mesh vertex each coarse vertex is; coarse_faces: (Fc, 3) int64;
    upsample_{indices,weights}: (V, 3) int64 / float32, full vertex v = sum_k w[v, k] * coarse[idx[v, k]];
    regressor: (J, V) float32, joints from full vertices; regressor_coarse: (J, Vc) float32 (= regressor @ U);
    template_vertices: (T, Vc, 3) float32 m, template_joints: (T, J, 3) float32 m (root-relative, camera axes);
    nearest_joints: (Vc, 2) int64, each coarse vertex's two nearest joints (nearest first);
    rest_vertices: (V, 3) float32, the default body, root-relative, camera axes."""

    faces: np.ndarray
    coarse_index: np.ndarray
    coarse_faces: np.ndarray
    upsample_indices: np.ndarray
    upsample_weights: np.ndarray
    regressor: np.ndarray
    regressor_coarse: np.ndarray
    template_vertices: np.ndarray
    template_joints: np.ndarray
    nearest_joints: np.ndarray
    rest_vertices: np.ndarray

    @property
    def num_vertices(self) -> int:
        return len(self.upsample_indices)

    @property
    def num_coarse(self) -> int:
        return len(self.coarse_index)

    def upsample(self, coarse: np.ndarray) -> np.ndarray:
        """(..., Vc, 3) coarse vertices -> (..., V, 3) full vertices, same frame and unit.
        The people and axes side by side as columns of one (Vc, ...) table, so that each of the three gathers copies
        whole rows: 2.6x faster than a gather of (..., V, 3, 3) and an einsum, the same sums in the same order."""
        coarse = np.asarray(coarse)
        lead = coarse.shape[:-2]
        table = np.moveaxis(coarse, -2, 0).reshape(coarse.shape[-2], -1)
        columns = self._upsample_columns
        full = table[columns[0][0]] * columns[0][1]
        for idx, w in columns[1:]:
            full += table[idx] * w
        # a view of the (V, ..., 3) table (not C-contiguous when there are leading axes): callers add the root next
        return np.moveaxis(full.reshape((self.num_vertices,) + lead + (3,)), 0, -2).astype(coarse.dtype, copy=False)

    @cached_property
    def _upsample_columns(self) -> tuple:
        """upsample's indices and weights as contiguous columns: ((V,) indices, (V, 1) weights) per neighbour."""
        idx, w = self.upsample_indices, self.upsample_weights
        return tuple((np.ascontiguousarray(idx[:, k]), np.ascontiguousarray(w[:, k, None]))
                     for k in range(idx.shape[1]))

    def coarse_mirror(self) -> tuple[np.ndarray, np.ndarray]:
        """Where each coarse vertex's mirror image (x -> -x) lies, as coarse vertices: indices (Vc, K) and
        weights (Vc, K) such that mirrored[c] = sum_k w[c, k] * body[idx[c, k]]. The full rest mesh is
        symmetric about x = 0 (to 0.3 mm) but the coarse one is not (183 of 431 vertices have no mirror
        vertex), so the mirror of coarse vertex c is the full vertex mirroring it, as upsampled from the
        coarse mesh."""
        full = self.rest_vertices
        pts = full[self.coarse_index] * np.array([-1.0, 1.0, 1.0], np.float32)
        mirror = np.array([np.argmin(((full - q) ** 2).sum(1)) for q in pts])
        return self.upsample_indices[mirror].astype(np.int64), self.upsample_weights[mirror].astype(np.float32)


def body_assets_npz(*, faces, coarse_index, coarse_faces, upsample, regressor, regressor_coarse,
                    template_vertices, template_joints, nearest_joints, rest_vertices, upsample_error_mm) -> bytes:
    """The assets file's bytes (the build tool writes them); `upsample` is a scipy CSR (V, Vc) with at most 3
    non-zeros a row."""
    upsample = upsample.tocsr()
    idx = np.zeros((upsample.shape[0], 3), np.int64)
    w = np.zeros((upsample.shape[0], 3), np.float32)
    for v in range(upsample.shape[0]):
        lo, hi = upsample.indptr[v], upsample.indptr[v + 1]
        idx[v, : hi - lo] = upsample.indices[lo:hi]
        w[v, : hi - lo] = upsample.data[lo:hi]
    buf = io.BytesIO()
    np.savez_compressed(
        buf, faces=faces.astype(np.int32), coarse_index=coarse_index.astype(np.int32),
        coarse_faces=coarse_faces.astype(np.int32), upsample_indices=idx.astype(np.int32), upsample_weights=w,
        regressor=regressor.astype(np.float32), regressor_coarse=regressor_coarse.astype(np.float32),
        template_vertices=template_vertices.astype(np.float32), template_joints=template_joints.astype(np.float32),
        nearest_joints=nearest_joints.astype(np.int32), rest_vertices=rest_vertices.astype(np.float32),
        joint_names=np.array(JOINT_NAMES), upsample_error_mm=np.asarray(upsample_error_mm, np.float32))
    return buf.getvalue()


@lru_cache(maxsize=4)
def load_body_assets(path: str | Path = DEFAULT_ASSETS) -> BodyAssets:
    """Load (and cache) the assets file written by tools/build_body_assets.py."""
    path = verified(Path(path))
    int64 = {"faces", "coarse_index", "coarse_faces", "upsample_indices", "nearest_joints"}
    try:
        with np.load(path) as data:
            names = tuple(str(n) for n in data["joint_names"])
            fields = {k: data[k].astype(np.int64 if k in int64 else np.float32)
                      for k in BodyAssets.__dataclass_fields__}
    except (OSError, ValueError, KeyError, zipfile.BadZipFile, EOFError) as exc:
        raise MugError(f"{path}: cannot load body assets ({type(exc).__name__}); reinstall mugcli, or rebuild them "
                       "with python tools/build_body_assets.py") from exc
    if names != JOINT_NAMES:
        raise MugError(f"{path}: joint order differs from this mugcli version; rebuild the body assets")
    assets = BodyAssets(**fields)
    if assets.regressor.shape != (NUM_JOINTS, assets.num_vertices):
        raise MugError(f"{path}: regressor shape {assets.regressor.shape} is wrong; rebuild the body assets")
    return assets


@dataclass(frozen=True)
class JointCentres:
    """Each layout's own joints as vertex regressors (joints.py "Each layout's own joints"; built by
    tools/build_body_assets.py --joint-centres): centre: (K, V) float32 over the full mesh, rows joints.CENTRE_NAMES
    (rig joint centres); surface: (S, V) float32, rows joints.SURFACE_EXTRA_NAMES. Rows sum to 1."""

    centre: np.ndarray
    surface: np.ndarray

    def layout_regressor(self, layout: str, assets: BodyAssets) -> np.ndarray:
        """(K, Vc) float32: the joints of `layout` (joints.LAYOUTS, its order) from the coarse mesh, as
        BodyAssets.regressor_coarse is ours: centre layouts from the rig's joint centres, the others from our 19
        joints and the surface extras."""
        up = _upsampling_matrix(assets)
        rows = []
        for name in LAYOUTS[layout]:
            if is_centre_layout(layout):
                rows.append(self.centre[CENTRE_NAMES.index(name)] @ up)
            elif name in JOINT_INDEX or name in SURFACE_ALIASES:
                rows.append(assets.regressor_coarse[JOINT_INDEX[SURFACE_ALIASES.get(name, name)]])
            else:
                rows.append(self.surface[SURFACE_EXTRA_NAMES.index(name)] @ up)
        return np.stack(rows).astype(np.float32)

    def centre_limbs_coarse(self, assets: BodyAssets) -> np.ndarray:
        """(12, Vc) float32: the rig joint centres of the 12 COCO limb joints (shoulders .. ankles, COCO order),
        from the coarse mesh: what a mocap-style layout gives in those slots (training's centre inputs)."""
        up = _upsampling_matrix(assets)
        return np.stack([self.centre[CENTRE_NAMES.index(n)] @ up for n in COCO17_NAMES[5:]]).astype(np.float32)


def _upsampling_matrix(assets: BodyAssets) -> np.ndarray:
    """(V, Vc) dense float32 upsampling matrix U of the assets (full = U @ coarse)."""
    up = np.zeros((assets.num_vertices, assets.num_coarse), np.float32)
    rows = np.repeat(np.arange(assets.num_vertices), assets.upsample_indices.shape[1])
    np.add.at(up, (rows, assets.upsample_indices.reshape(-1)), assets.upsample_weights.reshape(-1))
    return up


@lru_cache(maxsize=4)
def load_joint_centres(path: str | Path = JOINT_CENTRES) -> JointCentres:
    """Load (and cache) the file written by tools/build_body_assets.py --joint-centres."""
    path = verified(Path(path))
    try:
        with np.load(path) as data:
            centre_names = tuple(str(n) for n in data["centre_names"])
            surface_names = tuple(str(n) for n in data["surface_names"])
            out = JointCentres(data["centre_regressor"].astype(np.float32),
                               data["surface_regressor"].astype(np.float32))
    except (OSError, ValueError, KeyError, zipfile.BadZipFile, EOFError) as exc:
        raise MugError(f"{path}: cannot load the joint centres ({type(exc).__name__}); reinstall mugcli, or rebuild "
                       "them with python tools/build_body_assets.py --joint-centres") from exc
    if centre_names != CENTRE_NAMES or surface_names != SURFACE_EXTRA_NAMES:
        raise MugError(f"{path}: its joints differ from this mugcli version's; rebuild it with "
                       "python tools/build_body_assets.py --joint-centres")
    return out
