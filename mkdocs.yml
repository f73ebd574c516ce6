# The user documentation: `mkdocs build --strict` (CI runs it; a broken link or reference fails it).
# To add a page: put the Markdown file in docs/ and add one line under the section it belongs to.
site_name: gmrgp
site_description: Learning from demonstration with GMR-based Gaussian processes, a CasADi LQR and a simulated Franka Panda
docs_dir: docs
site_dir: site
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy

markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.snippets:  # `--8<-- "FILE:section"` includes a marked section of a file (one source for both)
      base_path: [.]
      check_paths: true

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            members_order: source
            heading_level: 2
            merge_init_into_class: true
            show_signature_annotations: true
            separate_signature: true
            filters: ["!^_"]
            inherited_members: true

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

nav:
  - Home: index.md
  - User guide:
      - Your own demonstrations: own-data.md
      - Your recordings on the robot: recordings.md
      - Errors: errors.md
      - Equations and conventions: equations.md
  - Experiments:
      - The peg-in-hole experiment: peg-in-hole.md
      - Compliance vs precision: compliance.md
      - When does MOGP miss the hole?: situations.md
      - The situation map on a Dask cluster: cluster.md
      - Online re-planning: online.md
      - The paper's figures and the baselines: figures.md
      - Benchmarks: benchmarks.md
      - "Held-out demonstrations: every method, one protocol": heldout.md
      - How the cost grows: cost.md
      - "Full pose: orientation, 6-D plan and impedance, the tilted hole": pose.md
      - "Contact: what compliance buys": contact.md
      - "Task frames: priors that follow the objects": task_frames.md
  - API reference:
      - gmrgp: api/gmrgp.md
      - control: api/control.md
      - robots: api/robots.md
