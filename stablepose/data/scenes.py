"""Synthetic tabletop scenes: parts resting on a table, distractors, occluders, a depth camera.

World frame: the table top is the plane ``z = 0`` (z up), centred at the origin. A scene is
drawn in a fixed order from one ``np.random.Generator`` (camera, objects, distractors,
occluders, sensor noise), so the same seed gives the same bytes.

- Camera: on a hemisphere around the table centre at T-LESS-like distances (0.5-0.9 m) and
  elevations (15-80 deg), looking at the centre, image rows pointing down the slope.
- Objects: a part rests on one of its stable faces (a convex-hull facet whose centre of mass
  projects inside it, chosen with probability proportional to its area), with random yaw;
  or, with probability ``1 - p_stable``, takes a uniformly random orientation a little above
  the table (as if held or falling). Objects keep their xy footprints (discs) apart, so they
  never interpenetrate, and lie entirely inside the image.
- Distractors: boxes and cylinders of random size (not library parts) on the table, anywhere
  around the objects; they occlude but are not instances.
- Occluders: thin bars floating between the camera and an object, clear of everything.

The frame is rendered once: each object's own ray hits give its full silhouette (``mask``),
the z-buffer gives what is visible (``mask_visib``). The table top (a 1.2 m square) is not a
mesh: it fills the pixels no mesh covers, by a closed-form ray-plane intersection, which
saves casting every pixel's ray against it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import trimesh

from stablepose.camera import Camera
from stablepose.checks import integer
from stablepose.data.render import Renderer, RenderResult, SensorModel
from stablepose.data.shapes import Part
from stablepose.geometry import (
    invert,
    make_transform,
    perpendicular_basis,
    random_rotation,
    rotation_about_axis,
)

__all__ = ["SceneInstance", "Scene", "make_scene", "look_at", "resting_faces"]

TABLE_SIZE = 1.2  # metres, square table top
PLACEMENT_RADIUS = 0.2  # metres, objects are placed within this disc around the centre
DISTRACTOR_RADIUS = 0.3  # metres
GAP = 0.003  # metres, minimum clearance between footprints
IMAGE_MARGIN = 2  # pixels kept free around every object's silhouette
MAX_TRIES = 60  # placement attempts per object


@dataclass
class SceneInstance:
    """One object in a scene (BOP ``scene_gt`` + ``scene_gt_info`` + masks).

    Attributes:
        obj_id: BOP object id of the part.
        part_index: index of the part in the list passed to ``make_scene``.
        T_m2c: (4, 4) float64 model-to-camera pose, metres.
        mask: (H, W) bool, the full silhouette as if the object were alone.
        mask_visib: (H, W) bool, the pixels where this object is the nearest surface.
        visib_fract: ``px_count_visib / px_count_all`` (0 when the object is not in view).
        px_count_all: pixels in ``mask``.
        px_count_visib: pixels in ``mask_visib``.
        bbox_obj: (x, y, w, h) of ``mask``, pixels; (-1, -1, -1, -1) if empty (BOP).
        bbox_visib: (x, y, w, h) of ``mask_visib``; (-1, -1, -1, -1) if empty.
    """

    obj_id: int
    part_index: int
    T_m2c: np.ndarray
    mask: np.ndarray
    mask_visib: np.ndarray
    visib_fract: float
    px_count_all: int
    px_count_visib: int
    bbox_obj: tuple[int, int, int, int]
    bbox_visib: tuple[int, int, int, int]


@dataclass
class Scene:
    """A rendered synthetic frame with its ground truth.

    Attributes:
        camera: intrinsics and image size.
        depth: (H, W) float64 metres after the sensor model, 0 = no reading.
        depth_clean: (H, W) float64 metres, the exact rendered depth, 0 = nothing hit.
        instance: (H, W) int32, index into ``instances`` of the visible object, -1 for table,
            distractors, occluders and background.
        surface: (H, W) int32, surface id (into the part's ``surfaces``) under the pixel,
            -1 where no part is visible.
        instances: the objects, in placement order.
        T_w2c: (4, 4) float64 world-to-camera transform (world: table top z = 0).
    """

    camera: Camera
    depth: np.ndarray
    depth_clean: np.ndarray
    instance: np.ndarray
    surface: np.ndarray
    instances: list[SceneInstance]
    T_w2c: np.ndarray


def look_at(eye, target=(0.0, 0.0, 0.0), up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """World-to-camera transform (4, 4) of a camera at ``eye`` looking at ``target``.

    Camera axes follow OpenCV: z forward, x right, y down (``up`` points up in the image).
    """
    eye, target, up = (np.asarray(v, dtype=np.float64) for v in (eye, target, up))
    z = target - eye
    if np.linalg.norm(z) < 1e-9:
        raise ValueError("look_at: eye and target coincide")
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:
        raise ValueError(f"look_at: viewing direction {z} is parallel to up {up}")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return invert(make_transform(np.stack([x, y, z], axis=1), eye))


def resting_faces(mesh: trimesh.Trimesh) -> tuple[np.ndarray, np.ndarray]:
    """Faces a rigid body can rest on: convex-hull facets under its centre of mass.

    A body lying on a table touches it with a facet (a planar face) of its convex hull; it
    stays there if the centre of mass projects, along the facet normal, inside the facet.
    Numerically, if no facet passes, the one nearest the centre of mass (always stable) is
    returned.

    Returns:
        normals: (K, 3) outward unit normals (model frame) of the stable facets.
        areas: (K,) their areas, square metres (a simple proxy for how often each occurs).
    """
    hull = mesh.convex_hull
    center = mesh.center_mass if mesh.is_watertight else hull.center_mass
    tri, n = hull.triangles, hull.face_normals
    height = np.sum((center - tri[:, 0]) * n, axis=1)  # signed distance, negative inside
    foot = center - height[:, None] * n
    inside = np.all(trimesh.triangles.points_to_barycentric(tri, foot) >= -1e-9, axis=1)
    in_facet = np.zeros(len(tri), dtype=bool)
    for faces in hull.facets:
        in_facet[faces] = True
    groups = list(hull.facets) + [[f] for f in np.flatnonzero(~in_facet)]
    stable = np.array([inside[g].any() for g in groups])
    if not stable.any():
        stable[np.argmax([height[g[0]] for g in groups])] = True
    normals = np.array([n[g[0]] for g, ok in zip(groups, stable, strict=True) if ok])
    areas = np.array([hull.area_faces[g].sum() for g, ok in zip(groups, stable, strict=True)
                      if ok])
    return normals, areas


def _rotation_between(a, b) -> np.ndarray:
    """Rotation (3, 3) taking unit vector ``a`` to unit vector ``b``."""
    axis = np.cross(a, b)
    sin, cos = np.linalg.norm(axis), float(a @ b)
    if sin < 1e-12:
        if cos > 0:
            return np.eye(3)
        axis = perpendicular_basis(a)[0]
    return rotation_about_axis(axis, math.atan2(sin, cos))


def _random_rest(mesh, rng, p_stable: float) -> tuple[np.ndarray, float]:
    """World rotation of a body on the table and the height of its model origin."""
    normals, areas = resting_faces(mesh)
    if rng.random() < p_stable:
        k = rng.choice(len(areas), p=areas / areas.sum())
        R = rotation_about_axis([0, 0, 1], rng.uniform(0, 2 * math.pi)) @ _rotation_between(
            normals[k], np.array([0.0, 0.0, -1.0]))
        lift = 0.0
    else:
        R = random_rotation(rng)
        lift = rng.uniform(0.002, 0.02)
    z_min = (np.asarray(mesh.convex_hull.vertices) @ R.T)[:, 2].min()
    return R, lift - z_min


def _in_image(points_w, T_w2c, camera: Camera) -> bool:
    """True if all world points project inside the image with IMAGE_MARGIN to spare."""
    p = points_w @ T_w2c[:3, :3].T + T_w2c[:3, 3]
    if np.any(p[:, 2] < 0.05):
        return False
    u = camera.fx * p[:, 0] / p[:, 2] + camera.cx
    v = camera.fy * p[:, 1] / p[:, 2] + camera.cy
    m = IMAGE_MARGIN
    return bool(u.min() >= m and v.min() >= m and u.max() <= camera.width - 1 - m
                and v.max() <= camera.height - 1 - m)


class _Layout:
    """Footprint discs and bounding spheres of everything placed so far (world frame)."""

    def __init__(self):
        self.discs: list[tuple[np.ndarray, float]] = []
        self.spheres: list[tuple[np.ndarray, float]] = []

    def place(self, mesh, R, z, radius, rng, view=None) -> np.ndarray | None:
        """Try positions in the disc of ``radius``; returns ``T_m2w`` (4, 4) or None.

        With ``view = (T_w2c, camera)`` a position is only taken if the whole body is in view.
        """
        hull = np.asarray(mesh.convex_hull.vertices) @ R.T
        reach = float(np.linalg.norm(hull[:, :2], axis=1).max())
        for _ in range(MAX_TRIES):
            r, phi = radius * math.sqrt(rng.random()), rng.uniform(0, 2 * math.pi)
            xy = np.array([r * math.cos(phi), r * math.sin(phi)])
            if any(np.linalg.norm(xy - c) < reach + rc + GAP for c, rc in self.discs):
                continue
            t = np.array([xy[0], xy[1], z])
            if view is not None and not _in_image(hull + t, *view):
                continue
            self.discs.append((xy, reach))
            center = (hull.max(axis=0) + hull.min(axis=0)) / 2 + t
            self.spheres.append((center, float(np.linalg.norm(hull + t - center, axis=1).max())))
            return make_transform(R, t)
        return None

    def clear_of(self, center, radius: float) -> bool:
        return all(np.linalg.norm(center - c) > radius + rc + GAP for c, rc in self.spheres)


def _distractor(rng) -> trimesh.Trimesh:
    if rng.random() < 0.5:
        return trimesh.creation.box(rng.uniform(0.03, 0.12, size=3))
    return trimesh.creation.cylinder(radius=rng.uniform(0.015, 0.05),
                                     height=rng.uniform(0.03, 0.15), sections=48)


def _occluder(layout: _Layout, n_objects: int, eye, rng):
    """A bar floating between the camera and one of the first ``n_objects`` placed bodies.

    Returns ``(mesh, T_m2w)``, or None if no position clear of everything was found.
    """
    size = np.array([rng.uniform(0.10, 0.25), rng.uniform(0.01, 0.03), rng.uniform(0.01, 0.03)])
    bar = trimesh.creation.box(size)
    half = float(np.linalg.norm(size)) / 2
    target, _ = layout.spheres[rng.integers(n_objects)]
    view = (eye - target) / np.linalg.norm(eye - target)
    for _ in range(MAX_TRIES):
        center = target + rng.uniform(0.2, 0.6) * (eye - target)
        long_axis = np.cross(view, rng.normal(size=3))
        R = _rotation_between(np.array([1.0, 0.0, 0.0]), long_axis / np.linalg.norm(long_axis))
        corners = np.asarray(bar.vertices) @ R.T + center
        if corners[:, 2].min() > GAP and layout.clear_of(center, half):
            return bar, make_transform(R, center)
    return None


def _add_table(result: RenderResult, camera: Camera, T_w2c: np.ndarray) -> None:
    """Fill the pixels no mesh covers with the table top, intersected in closed form.

    Everything stands on the table (z >= 0) and the camera is above it, so the table is
    never in front of a mesh: only missed pixels can see it. Updates ``result`` in place
    (depth, normals, cos_incidence; instance and surface stay -1).
    """
    H, W = result.depth.shape
    x = ((np.arange(W) - camera.cx) / camera.fx)[None, :]  # ray d = (x, y, 1), z = depth
    y = ((np.arange(H) - camera.cy) / camera.fy)[:, None]
    R, t = T_w2c[:3, :3], T_w2c[:3, 3]
    up = R[:, 2]  # world z in the camera frame; the table plane is up . p = up . t
    along = up[0] * x + up[1] * y + up[2]  # up . d
    with np.errstate(divide="ignore"):
        z = (up @ t) / along
    # World x and y of the hit point p = z d: column k of R dotted with (p - t).
    wx = (R[0, 0] * x + R[1, 0] * y + R[2, 0]) * z - R[:, 0] @ t
    wy = (R[0, 1] * x + R[1, 1] * y + R[2, 1]) * z - R[:, 1] @ t
    half = TABLE_SIZE / 2
    on = (result.instance < 0) & (z > 0) & (np.abs(wx) <= half) & (np.abs(wy) <= half)
    np.copyto(result.depth, z, where=on)
    np.copyto(result.normals, up, where=on[..., None])
    cos = -along / np.sqrt(x**2 + y**2 + 1.0)
    np.copyto(result.cos_incidence, cos, where=on)


def _bbox(mask: np.ndarray) -> tuple[int, int, int, int]:
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    if len(rows) == 0:
        return (-1, -1, -1, -1)
    return (int(cols[0]), int(rows[0]), int(cols[-1] - cols[0] + 1), int(rows[-1] - rows[0] + 1))


def _count_range(value, name: str) -> tuple[int, int]:
    pair = (value, value) if np.isscalar(value) else tuple(value)
    if len(pair) != 2:
        raise ValueError(f"{name}: expected a count or (min, max), found {value!r}")
    lo, hi = (integer(v, name) for v in pair)
    if lo > hi:
        raise ValueError(f"{name}: expected (min, max) with 0 <= min <= max, found {value!r}")
    return lo, hi


def make_scene(parts: list[Part], rng: np.random.Generator, camera: Camera | None = None,
               n_objects=(3, 6), n_distractors=(0, 2), sensor: SensorModel | None = None,
               n_occluders=(0, 1), p_stable: float = 0.8) -> Scene:
    """Draw and render one tabletop scene.

    Args:
        parts: the objects to draw from (library parts or ``Part.from_mesh`` wrappers). Each
            scene uses distinct parts while there are enough, then repeats.
        rng: ``np.random.Generator`` (or int seed); the only source of randomness.
        camera: intrinsics; default ``Camera.tless_primesense()`` (720 x 540).
        n_objects: (min, max) objects, inclusive. Fewer than max may fit; never fewer
            than min (else RuntimeError).
        n_distractors: (min, max) boxes/cylinders on the table that are not instances.
        sensor: depth corruption; default ``SensorModel()`` (Kinect-like). Use
            ``SensorModel.noiseless()`` for clean depth.
        n_occluders: (min, max) floating bars between camera and objects (best effort).
        p_stable: probability that an object rests on a stable face (else random
            orientation slightly above the table).

    Returns:
        Scene with depth, labels and one SceneInstance per object.
    """
    if not parts or not all(isinstance(p, Part) for p in parts):
        raise ValueError("parts: expected a non-empty list of Part")
    rng = np.random.default_rng(rng)
    camera = Camera.tless_primesense() if camera is None else camera
    sensor = SensorModel() if sensor is None else sensor
    if not isinstance(camera, Camera):
        raise ValueError(f"camera: expected a Camera or None, found {type(camera).__name__}")
    if not isinstance(sensor, SensorModel):
        raise ValueError(f"sensor: expected a SensorModel or None, found "
                         f"{type(sensor).__name__}")
    if not 0.0 <= p_stable <= 1.0:
        raise ValueError(f"p_stable: expected a probability, found {p_stable!r}")
    obj_lo, obj_hi = _count_range(n_objects, "n_objects")
    dis_lo, dis_hi = _count_range(n_distractors, "n_distractors")
    occ_lo, occ_hi = _count_range(n_occluders, "n_occluders")
    if obj_hi < 1:
        raise ValueError(f"n_objects: a scene needs at least one object, found {n_objects!r}")

    for _ in range(20):
        distance = rng.uniform(0.5, 0.9)
        elevation = math.radians(rng.uniform(15.0, 80.0))
        azimuth = rng.uniform(0.0, 2.0 * math.pi)
        eye = distance * np.array([math.cos(elevation) * math.cos(azimuth),
                                   math.cos(elevation) * math.sin(azimuth),
                                   math.sin(elevation)])
        T_w2c = look_at(eye)
        count = int(rng.integers(obj_lo, obj_hi + 1))
        chosen = (rng.permutation(len(parts))[:count] if count <= len(parts)
                  else rng.integers(len(parts), size=count))
        layout = _Layout()
        objects = []
        for k in chosen:
            mesh = parts[k].mesh
            R, z = _random_rest(mesh, rng, p_stable)
            T_m2w = layout.place(mesh, R, z, PLACEMENT_RADIUS, rng, view=(T_w2c, camera))
            if T_m2w is not None:
                objects.append((int(k), T_m2w))
        if len(objects) >= max(obj_lo, 1):
            break
    else:
        raise RuntimeError(f"make_scene: could not fit {obj_lo} objects in view in 20 layouts")

    extra_meshes, extra_poses = [], []
    for _ in range(int(rng.integers(dis_lo, dis_hi + 1))):
        mesh = _distractor(rng)
        R, z = _random_rest(mesh, rng, p_stable=1.0)
        T_m2w = layout.place(mesh, R, z, DISTRACTOR_RADIUS, rng)
        if T_m2w is not None:
            extra_meshes.append(mesh)
            extra_poses.append(T_m2w)
    for _ in range(int(rng.integers(occ_lo, occ_hi + 1))):
        occluder = _occluder(layout, len(objects), eye, rng)
        if occluder is not None:
            extra_meshes.append(occluder[0])
            extra_poses.append(occluder[1])

    meshes = [parts[k].mesh for k, _ in objects] + extra_meshes
    labels = [parts[k].face_surface for k, _ in objects] + [None] * len(extra_meshes)
    poses = [T_w2c @ T for _, T in objects] + [T_w2c @ T for T in extra_poses]
    result = Renderer(meshes, labels).render(camera, poses)
    _add_table(result, camera, T_w2c)
    depth = sensor.apply(result, rng)

    n = len(objects)
    is_object = (result.instance >= 0) & (result.instance < n)
    instance = np.where(is_object, result.instance, -1).astype(np.int32)
    surface = np.where(is_object, result.surface, -1).astype(np.int32)
    instances = []
    for i, (k, _) in enumerate(objects):
        mask, mask_visib = result.masks[i], instance == i
        n_all, n_visib = int(mask.sum()), int(mask_visib.sum())
        instances.append(SceneInstance(
            obj_id=parts[k].obj_id, part_index=k, T_m2c=poses[i], mask=mask,
            mask_visib=mask_visib, visib_fract=n_visib / n_all if n_all else 0.0,
            px_count_all=n_all, px_count_visib=n_visib, bbox_obj=_bbox(mask),
            bbox_visib=_bbox(mask_visib)))
    return Scene(camera=camera, depth=depth, depth_clean=result.depth, instance=instance,
                 surface=surface, instances=instances, T_w2c=T_w2c)
