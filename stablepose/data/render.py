"""Depth rendering by ray casting (Open3D, CPU) and a Kinect-like depth sensor model.

The renderer keeps one Open3D ``RaycastingScene`` per mesh, in the mesh's own model frame,
built once. To render, the camera rays of each object are moved into that object's frame
(``origin = -R^T t``, ``direction = R^T d``), which is exact, and only the rays inside the
projection of the object's bounding box are cast. Camera rays are ``d = ((u - cx) / fx,
(v - cy) / fy, 1)`` through pixel centres at integer ``(u, v)`` (the convention of
``camera.depth_to_points``), so the hit parameter along ``d`` *is* the depth ``z``. A
z-buffer over the objects gives the nearest hit per pixel; each object's own hits are its
full silhouette, free of charge.

The sensor model adds what a structured-light camera (Kinect v1, Primesense Carmine, as used
for T-LESS) does to a perfect depth image: axial noise that grows with depth squared
(Nguyen et al., "Modeling Kinect sensor noise for improved 3D reconstruction and tracking",
3DIMPVT 2012), disparity quantisation (Khoshelham and Elberink, Sensors 2012), and missing
readings at depth discontinuities and at grazing angles.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import numpy as np
import open3d as o3d
import trimesh

from stablepose.camera import Camera
from stablepose.checks import positive

__all__ = ["RenderResult", "Renderer", "render", "SensorModel"]


@dataclass
class RenderResult:
    """What a ray-cast frame contains; all arrays are ``(H, W)`` images unless stated.

    Attributes:
        depth: float64, metres (z in the camera frame), 0 where no mesh is hit.
        instance: int32, index of the hit mesh in the list given to the renderer, -1 for none.
        surface: int32, surface id of the hit face (from that mesh's ``face_surface``), -1
            where nothing is hit or the mesh has no face labels.
        normals: (H, W, 3) float64, unit outward normals of the hit faces in the camera frame;
            NaN where nothing is hit.
        cos_incidence: float64, cosine between the viewing ray and the surface normal
            (1 facing the camera, near 0 at grazing angles); NaN where nothing is hit.
        masks: (N, H, W) bool, the full silhouette of each mesh as if it were alone in the
            scene (all False for a hidden mesh).
    """

    depth: np.ndarray
    instance: np.ndarray
    surface: np.ndarray
    normals: np.ndarray
    cos_incidence: np.ndarray
    masks: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 0), dtype=bool))


def _check_pose(T, name: str) -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise ValueError(f"{name}: expected a finite (4, 4) transform or None, found shape "
                         f"{T.shape}")
    R = T[:3, :3]
    if (not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0
            or not np.allclose(T[3], [0, 0, 0, 1])):
        raise ValueError(f"{name}: expected a rigid transform (rotation, translation, last row "
                         f"0 0 0 1), found\n{T}")
    return T


@functools.lru_cache(maxsize=4)
def _camera_rays(K_bytes: bytes, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """Rays through the pixel centres of a camera (cached per intrinsics and size; read-only).

    Returns:
        rays: (H, W, 4) float32 rows ``(1, dx, dy, 1)``: a homogeneous 1, then the direction
            with z = 1, so that ``rays @ A`` with ``A = [[o, 0], [0, R]]`` (4 x 6) gives the
            ``(origin o, direction R^T d)`` 6-vectors that ``cast_rays`` wants, in one product.
        unit: (H, W, 3) float64 unit directions.
    """
    K = np.frombuffer(K_bytes, dtype=np.float64).reshape(3, 3)
    d = np.empty((height, width, 3))
    d[..., 0] = (np.arange(width) - K[0, 2]) / K[0, 0]
    d[..., 1] = ((np.arange(height) - K[1, 2]) / K[1, 1])[:, None]
    d[..., 2] = 1.0
    rays = np.concatenate([np.ones((height, width, 1)), d], axis=-1).astype(np.float32)
    unit = d / np.linalg.norm(d, axis=-1, keepdims=True)
    rays.flags.writeable = False
    unit.flags.writeable = False
    return rays, unit


class Renderer:
    """Ray-casting depth renderer for a fixed set of meshes.

    Args:
        meshes: list of ``trimesh.Trimesh``, metres, each in its model frame.
        face_surfaces: optional list (one per mesh, entries may be None) of ``(F,)`` int
            arrays giving the surface id of every face.

    Example:
        >>> r = Renderer([part.mesh], [part.face_surface])          # doctest: +SKIP
        >>> out = r.render(Camera.tless_primesense(), [T_m2c])      # doctest: +SKIP
    """

    def __init__(self, meshes, face_surfaces=None):
        if isinstance(meshes, trimesh.Trimesh):
            raise ValueError("meshes: expected a list of trimesh meshes (Renderer([mesh]) for "
                             "one), found a single Trimesh")
        meshes = list(meshes)
        if face_surfaces is None:
            face_surfaces = [None] * len(meshes)
        face_surfaces = list(face_surfaces)
        if len(face_surfaces) != len(meshes):
            raise ValueError(f"face_surfaces: expected one entry per mesh ({len(meshes)}), "
                             f"found {len(face_surfaces)}")
        self._scenes, self._corners = [], []
        normals, labels_all, self._face_offset = [], [], [0]
        for i, (mesh, labels) in enumerate(zip(meshes, face_surfaces, strict=True)):
            if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
                raise ValueError(f"meshes[{i}]: expected a non-empty trimesh.Trimesh, found "
                                 f"{type(mesh).__name__}")
            n_faces = len(mesh.faces)
            if labels is None:
                labels = np.full(n_faces, -1)
            labels = np.asarray(labels)
            if labels.shape != (n_faces,) or not np.issubdtype(labels.dtype, np.integer):
                raise ValueError(f"face_surfaces[{i}]: expected an int array of shape "
                                 f"({n_faces},), found {labels.dtype} {labels.shape}")
            scene = o3d.t.geometry.RaycastingScene()
            scene.add_triangles(o3d.core.Tensor(np.asarray(mesh.vertices, dtype=np.float32)),
                                o3d.core.Tensor(np.asarray(mesh.faces, dtype=np.uint32)))
            self._scenes.append(scene)
            normals.append(np.asarray(mesh.face_normals, dtype=np.float64))
            labels_all.append(labels.astype(np.int32))
            self._face_offset.append(self._face_offset[-1] + n_faces)
            lo, hi = mesh.bounds
            self._corners.append(np.array([[x, y, z] for x in (lo[0], hi[0])
                                           for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]))
        # Faces of all meshes in one table: global face index = offset of the mesh + local index.
        self._face_normals = np.concatenate(normals) if normals else np.zeros((0, 3))
        self._face_labels = np.concatenate(labels_all) if labels_all else np.zeros(0, np.int32)
        self._face_offset = np.asarray(self._face_offset, dtype=np.int64)  # (N + 1,)

    def __len__(self) -> int:
        return len(self._scenes)

    def _window(self, i: int, T: np.ndarray, camera: Camera):
        """Pixel rows/cols that can see mesh ``i``: the projection of its box, or all."""
        c = self._corners[i] @ T[:3, :3].T + T[:3, 3]
        if np.all(c[:, 2] <= 0):
            return None
        if np.any(c[:, 2] <= 1e-6):
            return slice(0, camera.height), slice(0, camera.width)
        u = camera.fx * c[:, 0] / c[:, 2] + camera.cx
        v = camera.fy * c[:, 1] / c[:, 2] + camera.cy
        c0, c1 = max(int(np.floor(u.min())) - 1, 0), min(int(np.ceil(u.max())) + 2, camera.width)
        r0, r1 = max(int(np.floor(v.min())) - 1, 0), min(int(np.ceil(v.max())) + 2,
                                                          camera.height)
        if c0 >= c1 or r0 >= r1:
            return None
        return slice(r0, r1), slice(c0, c1)

    def render(self, camera: Camera, poses) -> RenderResult:
        """Render all meshes at their poses.

        Args:
            camera: intrinsics and image size.
            poses: one ``T_m2c`` (4, 4) per mesh, metres; ``None`` hides that mesh.

        Returns:
            RenderResult of size ``(camera.height, camera.width)``.
        """
        if not isinstance(camera, Camera):
            raise ValueError(f"camera: expected a Camera, found {type(camera).__name__}")
        poses = list(poses)
        if len(poses) != len(self._scenes):
            raise ValueError(f"poses: expected one pose per mesh ({len(self._scenes)}), found "
                             f"{len(poses)}")
        poses = [None if T is None else _check_pose(T, f"poses[{i}]")
                 for i, T in enumerate(poses)]
        H, W = camera.height, camera.width
        rays, unit_rays = _camera_rays(camera.K.tobytes(), camera.width, camera.height)
        depth = np.full((H, W), np.inf)
        instance = np.full((H, W), -1, dtype=np.int32)
        primitive = np.zeros((H, W), dtype=np.int64)
        masks = np.zeros((len(poses), H, W), dtype=bool)
        for i, T in enumerate(poses):
            window = None if T is None else self._window(i, T, camera)
            if window is None:
                continue
            R, t = T[:3, :3], T[:3, 3]
            to_model = np.zeros((4, 6), dtype=np.float32)
            to_model[0, :3] = -R.T @ t  # the camera centre in the model frame
            to_model[1:, 3:] = R  # row d times R is (R^T d)^T
            local = rays[window] @ to_model
            hit = self._scenes[i].cast_rays(o3d.core.Tensor.from_numpy(local))
            z = hit["t_hit"].numpy()
            masks[i][window] = np.isfinite(z)
            closer = z < depth[window]
            # Basic slices are views, so these write into the full images.
            np.copyto(depth[window], z, where=closer)
            np.copyto(instance[window], i, where=closer)
            np.copyto(primitive[window], hit["primitive_ids"].numpy(), where=closer)

        # Global face index per pixel; misses point at the extra last row (NaN normal, label -1).
        hit_any = instance >= 0
        face = np.where(hit_any, primitive + self._face_offset[instance], len(self._face_labels))
        normals_cam = np.full((len(self._face_labels) + 1, 3), np.nan)
        for i, T in enumerate(poses):
            if T is not None:
                first, last = self._face_offset[i], self._face_offset[i + 1]
                normals_cam[first:last] = self._face_normals[first:last] @ T[:3, :3].T
        normals = normals_cam[face]
        surface = np.append(self._face_labels, -1).astype(np.int32)[face]
        depth[~hit_any] = 0.0
        cos_incidence = -np.einsum("hwk,hwk->hw", unit_rays, normals)
        return RenderResult(depth=depth, instance=instance, surface=surface, normals=normals,
                            cos_incidence=cos_incidence, masks=masks)


def render(camera: Camera, meshes, poses, face_surfaces=None) -> RenderResult:
    """Render ``meshes`` at ``poses`` once (builds a throw-away Renderer); see Renderer."""
    return Renderer(meshes, face_surfaces).render(camera, poses)


@dataclass(frozen=True)
class SensorModel:
    """Kinect/Primesense-like corruption of a perfect depth image (all parts switchable).

    Order of operations: dropouts are decided on the clean image, then axial noise is added,
    then depth is quantised, then dropped pixels are set to 0.

    Attributes:
        axial_noise: add Gaussian noise along z with std ``noise_a + noise_b * (z - noise_z0)^2``
            metres. Defaults are Nguyen et al. (2012), eq. for 10-60 deg incidence:
            ``sigma(z) = 0.0012 + 0.0019 (z - 0.4)^2`` (1.3 mm at 0.7 m).
        quantization: ``"disparity"`` rounds the disparity ``focal_baseline / z`` to steps of
            ``disparity_step`` pixels (depth steps grow as ``z^2``: 1.4 mm at 0.7 m with the
            Kinect's 580 px x 7.5 cm and 1/8 px sub-pixel steps); ``"mm"`` rounds depth to
            1 mm; ``None`` keeps float depth.
        edge_jump: metres; a pixel whose 4-neighbour differs by more than this in depth, or
            has no depth, lies on a depth edge.
        edge_dropout: probability that an edge pixel has no reading (0 disables).
        grazing_cos: pixels whose ``cos_incidence`` is below this have no reading
            (0 disables; the default 0.17 is about 80 deg). Needs a RenderResult.
    """

    axial_noise: bool = True
    noise_a: float = 0.0012
    noise_b: float = 0.0019
    noise_z0: float = 0.4
    quantization: str | None = "disparity"
    focal_baseline: float = 580.0 * 0.075
    disparity_step: float = 1.0 / 8.0
    edge_jump: float = 0.01
    edge_dropout: float = 0.5
    grazing_cos: float = 0.17

    def __post_init__(self):
        if self.quantization not in ("disparity", "mm", None):
            raise ValueError(f"SensorModel.quantization: expected 'disparity', 'mm' or None, "
                             f"found {self.quantization!r}")
        if not 0.0 <= self.edge_dropout <= 1.0:
            raise ValueError(f"SensorModel.edge_dropout: expected a probability, found "
                             f"{self.edge_dropout}")
        if not 0.0 <= self.grazing_cos < 1.0:
            raise ValueError(f"SensorModel.grazing_cos: expected a cosine in [0, 1), found "
                             f"{self.grazing_cos}")
        for name in ("noise_a", "noise_b", "noise_z0"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) >= 0):
                raise ValueError(f"SensorModel.{name}: expected a finite value >= 0, found "
                                 f"{getattr(self, name)}")
        for name in ("focal_baseline", "disparity_step"):
            positive(getattr(self, name), f"SensorModel.{name}")
        if not self.edge_jump > 0:  # inf: no depth edges
            raise ValueError(f"SensorModel.edge_jump: expected > 0, found {self.edge_jump}")

    @classmethod
    def noiseless(cls) -> SensorModel:
        """A sensor that returns the clean depth unchanged."""
        return cls(axial_noise=False, quantization=None, edge_dropout=0.0, grazing_cos=0.0)

    def sigma(self, z) -> np.ndarray:
        """Axial noise std (metres) at depth ``z`` (metres)."""
        return self.noise_a + self.noise_b * (np.asarray(z, dtype=np.float64) - self.noise_z0) ** 2

    def apply(self, result_or_depth, rng) -> np.ndarray:
        """Corrupt a clean depth image.

        Args:
            result_or_depth: a RenderResult, or an (H, W) depth image in metres (then the
                grazing-angle dropout is skipped: it needs ``cos_incidence``).
            rng: ``np.random.Generator`` or int seed; same seed, same output.

        Returns:
            (H, W) float64 depth in metres, 0 where there is no reading.
        """
        if isinstance(result_or_depth, RenderResult):
            depth, cos = result_or_depth.depth, result_or_depth.cos_incidence
        else:
            depth, cos = result_or_depth, None
        depth = np.asarray(depth, dtype=np.float64)
        if depth.ndim != 2:
            raise ValueError(f"depth: expected an (H, W) image, found shape {depth.shape}")
        rng = np.random.default_rng(rng)
        valid = np.isfinite(depth) & (depth > 0)
        z = np.where(valid, depth, 0.0)

        drop = np.zeros(z.shape, dtype=bool)
        if self.edge_dropout > 0:
            edge = np.zeros(z.shape, dtype=bool)
            padded = np.pad(z, 1, mode="edge")
            for dr, dc in ((0, 1), (2, 1), (1, 0), (1, 2)):
                nb = padded[dr:dr + z.shape[0], dc:dc + z.shape[1]]
                edge |= (nb <= 0) | (np.abs(nb - z) > self.edge_jump)
            drop |= valid & edge & (rng.random(z.shape) < self.edge_dropout)
        if self.grazing_cos > 0 and cos is not None:
            drop |= valid & (np.nan_to_num(cos, nan=1.0) < self.grazing_cos)

        if self.axial_noise:
            z = z + rng.normal(size=z.shape) * self.sigma(z)
        if self.quantization == "disparity":
            step = self.disparity_step
            disparity = np.round(self.focal_baseline / np.where(valid, z, 1.0) / step) * step
            z = self.focal_baseline / np.maximum(disparity, step)
        elif self.quantization == "mm":
            z = np.round(z * 1000.0) / 1000.0
        return np.where(valid & ~drop & (z > 0), z, 0.0)
