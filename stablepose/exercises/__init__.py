"""Exercises with automatic checkers, for the notebooks in ``notebooks/exercises/``.

Each ``check_<name>(answer)`` runs the student's function ``answer`` on cases it builds itself
(seeded, so the same every time, except where fresh random cases keep a constant from passing),
compares the result with the kit's own implementation (or with the known truth of a synthetic
shape) and either prints a short success message or raises :class:`ExerciseError` explaining,
in plain words, what went wrong: a wrong shape, missing centring or scaling, unnormalised
normals, unsorted eigenvalues, an overflowing ``exp``... It never prints the value it expected,
and it refuses an answer that calls the kit's implementation of the exercise.

Exercise notebooks call :func:`attempt`, which prints the hint of a wrong answer, and reports a
function that still raises ``NotImplementedError`` as "not solved yet", without failing, so the
notebooks run in CI unsolved; the solution notebooks call the checkers directly (in IPython an
``ExerciseError`` shows its message alone, without a traceback).

One module per chapter, on a shared core (:mod:`stablepose.exercises._core`: the error type,
:func:`attempt`, the guarded call and the reference refusal); this package re-exports the
checkers. Chapters (exercise numbers as in the notebooks):

- 01 stability: :func:`check_covariance`, :func:`check_score`, :func:`check_count_slippable`,
  :func:`check_stable_triplets`;
- 02 patches: :func:`check_fit_plane`, :func:`check_planar_cell`, :func:`check_fit_cylinder`,
  :func:`check_patch_iou`;
- 03 network: :func:`check_farthest_point_sample`, :func:`check_ball_query`,
  :func:`check_head_input_sizes`;
- 04 losses: :func:`check_point_to_point_loss`, :func:`check_point_to_plane_loss`,
  :func:`check_point_to_axis_loss`, :func:`check_free_twists`;
- 05 symmetry: :func:`check_assignment`, :func:`check_symmetric_loss`, :func:`check_quat_mean`,
  :func:`check_reconcile`;
- 06 evaluation: :func:`check_add`, :func:`check_adi`, :func:`check_mssd`, :func:`check_recall`,
  :func:`check_vsd`, :func:`check_10deg10cm` (category level).

Checkers that need torch (chapters 03 and 04, and 05's symmetric loss) import it when called.
"""

from stablepose.exercises._core import ExerciseError, attempt
from stablepose.exercises.ch01_stability import (
    check_count_slippable,
    check_covariance,
    check_score,
    check_stable_triplets,
)
from stablepose.exercises.ch02_patches import (
    check_fit_cylinder,
    check_fit_plane,
    check_patch_iou,
    check_planar_cell,
)
from stablepose.exercises.ch03_network import (
    check_ball_query,
    check_farthest_point_sample,
    check_head_input_sizes,
)
from stablepose.exercises.ch04_losses import (
    check_free_twists,
    check_point_to_axis_loss,
    check_point_to_plane_loss,
    check_point_to_point_loss,
)
from stablepose.exercises.ch05_symmetry import (
    check_assignment,
    check_quat_mean,
    check_reconcile,
    check_symmetric_loss,
)
from stablepose.exercises.ch06_evaluation import (
    check_10deg10cm,
    check_add,
    check_adi,
    check_mssd,
    check_recall,
    check_vsd,
)

__all__ = [
    "ExerciseError",
    "attempt",
    "check_covariance",
    "check_score",
    "check_count_slippable",
    "check_stable_triplets",
    "check_fit_plane",
    "check_planar_cell",
    "check_fit_cylinder",
    "check_patch_iou",
    "check_farthest_point_sample",
    "check_ball_query",
    "check_head_input_sizes",
    "check_point_to_point_loss",
    "check_point_to_plane_loss",
    "check_point_to_axis_loss",
    "check_free_twists",
    "check_assignment",
    "check_symmetric_loss",
    "check_quat_mean",
    "check_reconcile",
    "check_add",
    "check_adi",
    "check_mssd",
    "check_recall",
    "check_vsd",
    "check_10deg10cm",
]
