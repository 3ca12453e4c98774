"""Procedural part categories: parametric families of the library parts, for category-level pose.

A category is a family of parts built with the same primitives and exact booleans as the fixed
library parts (:mod:`stablepose.data.shapes`), so every instance has exact surface labels and
exact symmetries. Its dimensions and feature counts are drawn from documented ranges
(:data:`CATEGORIES`), deterministically: instance ``i`` of category ``c`` under ``seed`` draws
from ``np.random.SeedSequence([seed, index of c in CATEGORY_NAMES, i])``, and every length is
rounded to 0.1 mm (every fraction to 1e-4).

Canonical frame (the category-level pose is defined by it, as NOCS defines one per category):
every instance is centred on its bounding-box centre, as the library parts are, and its axes
follow the category's convention (:attr:`Category.axes`), which holds for every instance
because the builder places every feature along the same axes whatever the dimensions. The
symmetries of an instance are those of its category: the same rotations about the same axes
through the origin, so an instance's ``models_info`` symmetries are its category's.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from stablepose.checks import integer
from stablepose.data.shapes import (
    FLIP_X,
    Z_AXIS,
    Part,
    PartBuilder,
    exact_rotation,
    placement,
    regular_polygon,
)

__all__ = ["Category", "CATEGORIES", "CATEGORY_NAMES", "CategoryInstance", "draw_dims",
           "make_instance"]

DECIMALS = 4  # drawn values are rounded to 1e-4: 0.1 mm for lengths in metres


@dataclass(frozen=True)
class Category:
    """A parametric family of parts.

    Attributes:
        name: identifier, e.g. ``"hex_nut"``.
        axes: the canonical frame's axis convention, in words (origin: bounding-box centre).
        lengths: dimension name -> (low, high) range, metres (or a dimensionless fraction
            where the name ends in ``_frac``), drawn uniformly.
        counts: feature name -> the integer values it is drawn from, uniformly.
        build: ``(builder, dims) -> (solid, discrete generators, continuous axis)``, as the
            library builders of :mod:`stablepose.data.shapes`.
    """

    name: str
    axes: str
    lengths: dict[str, tuple[float, float]]
    counts: dict[str, tuple[int, ...]]
    build: Callable


def _flanged_cylinder(b: PartBuilder, d: dict):
    rs = d["shaft_radius"]
    solid = (b.cylinder(rs, 0.0, d["shaft_length"])
             + b.cylinder(rs + d["flange_overhang"], 0.0, d["flange_thickness"]))
    return solid, [], Z_AXIS


def _tube(b: PartBuilder, d: dict):
    half = d["length"] / 2.0
    return b.tube(d["outer_radius"], d["outer_radius"] - d["wall"], -half, half), [FLIP_X], Z_AXIS


def _hex_nut(b: PartBuilder, d: dict):
    af = d["across_flats"]
    half = d["thickness_frac"] * af / 2.0
    hexagon = regular_polygon(6, af / 2.0 / math.cos(math.pi / 6))
    solid = b.prism(hexagon, -half, half) - b.cylinder(d["bore_frac"] * af / 2.0, -half - 0.005,
                                                       half + 0.005)
    return solid, [exact_rotation(Z_AXIS, 60), FLIP_X], None


def _square_flange(b: PartBuilder, d: dict):
    side, pt = d["side"], d["plate_thickness"]
    rb = d["boss_radius_frac"] * side
    top = pt + d["boss_height"]
    solid = b.box((side, side, pt), (0, 0, pt / 2.0)) + b.cylinder(rb, pt / 2.0, top)
    solid -= b.cylinder(d["bore_frac"] * rb, -0.01, top + 0.01)
    if d["holes"]:
        c = 0.36 * side  # corner holes: 0.14 x side from both edges
        for x, y in [(c, c), (-c, c), (-c, -c), (c, -c)]:
            solid -= b.cylinder(d["hole_radius"], -0.01, pt + 0.01, placement("z", (x, y, 0.0)))
    return solid, [exact_rotation(Z_AXIS, 90)], None


def _slotted_plate(b: PartBuilder, d: dict):
    length, t = d["length"], d["thickness"]
    solid = b.box((length, d["width"], t))
    x = d["slot_length"] / 2.0 + d["boss_gap"] + d["boss_radius"]
    for sx in (-x, x):
        solid += b.cylinder(d["boss_radius"], 0.0, t / 2.0 + d["boss_height"],
                            placement("z", (sx, 0.0, 0.0)))
    solid -= b.box((d["slot_length"], d["slot_width"], 3.0 * t))
    return solid, [exact_rotation(Z_AXIS, 180)], None


def _l_bracket(b: PartBuilder, d: dict):
    bl, uh, w, t = d["base_length"], d["upright_height"], d["width"], d["thickness"]
    solid = b.box((bl, w, t), (bl / 2.0, 0.0, t / 2.0)) + b.box((t, w, uh), (t / 2.0, 0.0,
                                                                            uh / 2.0))
    x = t + 0.6 * (bl - t)
    ys = (0.0,) if d["base_holes"] == 1 else (-w / 4.0, w / 4.0)
    for y in ys:
        solid -= b.cylinder(d["hole_radius"], -0.01, t + 0.01, placement("z", (x, y, 0.0)))
    if d["upright_hole"]:
        solid -= b.cylinder(d["hole_radius"], -0.01, t + 0.01,
                            placement("x", (0.0, 0.0, t + 0.6 * (uh - t))))
    return solid, [], None


def _pillow_block(b: PartBuilder, d: dict):
    bl, bt, depth = d["base_length"], d["base_thickness"], d["depth"]
    uw, uh = d["upright_width"], d["upright_height"]
    xu = -bl / 2.0 + d["upright_inset"] + uw / 2.0
    solid = b.box((bl, depth, bt), (0.0, 0.0, bt / 2.0)) + b.box((uw, depth, uh),
                                                                 (xu, 0.0, uh / 2.0))
    rb = d["bore_frac"] * min(uw, uh - bt) / 2.0
    solid -= b.cylinder(rb, -depth, depth, placement("y", (xu, 0.0, (bt + uh) / 2.0)))
    if d["mounting_hole"]:
        x = (xu + uw / 2.0 + bl / 2.0) / 2.0  # middle of the free base
        solid -= b.cylinder(d["hole_radius"], -0.01, bt + 0.01, placement("z", (x, 0.0, 0.0)))
    return solid, [], None


def _housing(b: PartBuilder, d: dict):
    L, W, H, w = d["length"], d["width"], d["height"], d["wall"]
    solid = b.box((L, W, H)) - b.box((L - 2 * w, W - 2 * w, H), (0.0, 0.0, w))
    rb = d["boss_radius"]
    solid += b.cylinder(rb, L / 2.0 - w / 2.0, L / 2.0 + d["boss_length"], placement("x"))
    solid -= b.cylinder(d["bore_frac"] * rb, L / 2.0 - w - 0.005,
                        L / 2.0 + d["boss_length"] + 0.005, placement("x"))
    if d["wall_hole"]:
        solid -= b.cylinder(d["hole_radius"], -W / 2.0 - 0.005, -W / 2.0 + w + 0.002,
                            placement("y", (L / 4.0, 0.0, w / 2.0)))
    return solid, [], None


CATEGORIES: dict[str, Category] = {c.name: c for c in (
    Category("flanged_cylinder",
             "z: the shaft axis, from the flange towards the shaft's end (continuous about z)",
             dict(shaft_radius=(0.012, 0.024), shaft_length=(0.05, 0.09),
                  flange_overhang=(0.010, 0.025), flange_thickness=(0.008, 0.016)),
             {}, _flanged_cylinder),
    Category("tube", "z: the pipe axis (continuous about z, plus the half turn about x)",
             dict(outer_radius=(0.016, 0.032), wall=(0.003, 0.008), length=(0.06, 0.12)),
             {}, _tube),
    Category("hex_nut", "z: the bore axis; x: towards a corner of the hexagon (D6)",
             dict(across_flats=(0.03, 0.06), thickness_frac=(0.3, 0.5),
                  bore_frac=(0.4, 0.6)),
             {}, _hex_nut),
    Category("square_flange",
             "z: the boss axis, from the plate towards the boss top; x, y: along the plate's "
             "edges (C4 about z)",
             dict(side=(0.07, 0.11), plate_thickness=(0.008, 0.014),
                  boss_radius_frac=(0.2, 0.3), boss_height=(0.02, 0.045),
                  bore_frac=(0.4, 0.65), hole_radius=(0.004, 0.006)),
             dict(holes=(0, 4)), _square_flange),
    Category("slotted_plate",
             "z: the plate normal, towards the bosses; x: the long edge (C2 about z)",
             dict(length=(0.11, 0.14), width=(0.04, 0.06), thickness=(0.006, 0.010),
                  boss_radius=(0.006, 0.010), boss_height=(0.008, 0.016),
                  boss_gap=(0.004, 0.012), slot_length=(0.02, 0.035),
                  slot_width=(0.008, 0.012)),
             {}, _slotted_plate),
    Category("l_bracket",
             "x: along the base leg, away from the upright; z: up the upright; y: across "
             "both legs (asymmetric: the base is always longer than the upright)",
             dict(base_length=(0.08, 0.11), upright_height=(0.045, 0.07),
                  width=(0.04, 0.06), thickness=(0.006, 0.010), hole_radius=(0.004, 0.006)),
             dict(base_holes=(1, 2), upright_hole=(0, 1)), _l_bracket),
    Category("pillow_block",
             "z: up from the base's underside; x: along the base, from the upright towards "
             "the free end; y: along the bore (asymmetric)",
             dict(base_length=(0.09, 0.13), base_thickness=(0.010, 0.015),
                  depth=(0.035, 0.05), upright_width=(0.035, 0.05),
                  upright_height=(0.035, 0.055), upright_inset=(0.005, 0.012),
                  bore_frac=(0.45, 0.7), hole_radius=(0.003, 0.0045)),
             dict(mounting_hole=(0, 1)), _pillow_block),
    Category("housing",
             "z: out of the open top; x: towards the side boss; y: the wall hole, when there "
             "is one, is in the -y wall (asymmetric)",
             dict(length=(0.07, 0.10), width=(0.05, 0.07), height=(0.03, 0.05),
                  wall=(0.004, 0.008), boss_radius=(0.007, 0.011),
                  boss_length=(0.012, 0.022), bore_frac=(0.5, 0.7),
                  hole_radius=(0.004, 0.006)),
             dict(wall_hole=(0, 1)), _housing),
)}
"""The categories, each with its axis convention and the ranges its instances draw from."""

#: Category names in order (the position is the category's index in the seed).
CATEGORY_NAMES: tuple[str, ...] = tuple(CATEGORIES)


@dataclass
class CategoryInstance:
    """One drawn member of a category.

    Attributes:
        category: the category's name.
        instance: the instance number (its seed).
        dims: the drawn dimensions (metres, or fractions for ``*_frac``) and feature counts.
        part: the part, in the category's canonical frame.
    """

    category: str
    instance: int
    dims: dict
    part: Part


def _category(name: str) -> Category:
    if name not in CATEGORIES:
        raise ValueError(f"category: unknown {name!r}; expected one of {CATEGORY_NAMES}")
    return CATEGORIES[name]


def draw_dims(category: str, instance: int, seed: int = 0) -> dict:
    """The dimensions and feature counts of instance ``instance`` of ``category``.

    Lengths are drawn uniformly from their ranges, in the category's order, then rounded to
    :data:`DECIMALS` decimals (0.1 mm); counts are drawn uniformly from their values.

    Returns:
        dict name -> float (lengths, metres; fractions) or int (counts).
    """
    spec = _category(category)
    rng = np.random.default_rng(np.random.SeedSequence(
        [integer(seed, "seed", 0), CATEGORY_NAMES.index(category),
         integer(instance, "instance", 0)]))
    dims = {k: round(float(rng.uniform(lo, hi)), DECIMALS) for k, (lo, hi) in spec.lengths.items()}
    dims.update({k: int(rng.choice(values)) for k, values in spec.counts.items()})
    return dims


def make_instance(category: str, instance: int, obj_id: int = 1, seed: int = 0
                  ) -> CategoryInstance:
    """Build instance ``instance`` of ``category`` as a Part named ``CATEGORY_III``.

    Args:
        category: one of :data:`CATEGORY_NAMES`.
        instance: instance number (>= 0).
        obj_id: the BOP object id the part gets.
        seed: master seed of the draw (:func:`draw_dims`).
    """
    dims = draw_dims(category, instance, seed)
    builder = PartBuilder()
    solid, discrete, axis = _category(category).build(builder, dims)
    part = builder.finish(solid, f"{category}_{instance:03d}", obj_id, discrete, axis)
    return CategoryInstance(category, int(instance), dims, part)
