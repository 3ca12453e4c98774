# The instructor's edition (the default). The student edition, book/_toc_student.yml, is the
# same without the "Solutions" part: keep the two in step.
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
  - caption: Solutions
    chapters:
      - file: solutions
        sections:
          - file: notebooks/exercises/solutions/01_stability_solutions
          - file: notebooks/exercises/solutions/02_patches_solutions
          - file: notebooks/exercises/solutions/03_network_solutions
          - file: notebooks/exercises/solutions/04_losses_solutions
          - file: notebooks/exercises/solutions/05_symmetry_solutions
          - file: notebooks/exercises/solutions/06_evaluation_solutions
  - caption: Reference
    chapters:
      - file: reproducing
      - file: training_cpu
      - file: glossary
      - file: references
