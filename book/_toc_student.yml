# The student edition: book/_toc.yml without the "Solutions" part (keep the two in step).
# Build it with `jupyter-book build book --toc book/_toc_student.yml`.
format: jb-book
root: intro
parts:
  - caption: The course
    chapters:
      - file: notebooks/01_stability_theory
      - file: notebooks/02_patch_extraction
      - file: notebooks/03_network
      - file: notebooks/04_losses
      - file: notebooks/05_symmetry
      - file: notebooks/06_evaluation
  - caption: Exercises
    chapters:
      - file: exercises
        sections:
          - file: notebooks/exercises/01_stability_exercises
          - file: notebooks/exercises/02_patches_exercises
          - file: notebooks/exercises/03_network_exercises
          - file: notebooks/exercises/04_losses_exercises
          - file: notebooks/exercises/05_symmetry_exercises
          - file: notebooks/exercises/06_evaluation_exercises
  - caption: Reference
    chapters:
      - file: reproducing
      - file: training_cpu
      - file: glossary
      - file: references
