# The documentation site: `make docs` (mkdocs build --strict -> results/site).
site_name: metacal
site_description: Feedback-calibrated meta-adaptive disturbance estimation for quadrotors, built on CasADi
docs_dir: docs
site_dir: results/site
strict: true
theme:
  name: mkdocs
nav:
  - Home: index.md
  - Quick start: quickstart.md
  - Architecture: architecture.md
  - Conventions: conventions.md
  - File formats: formats.md
  - Command line: cli.md
  - Benchmark protocol: protocol.md
  - Certificates: certificates.md
  - Your own flights: real-data.md
  - "Real-like data: findings": science.md
  - Simulation: simulation.md
  - MPC: mpc.md
  - Cortex-M in QEMU: target.md
  - Reliability: reliability.md
  - The paper: paper.md
  - Results: results.md
  - Limitations: limitations.md
  - Python API: api.md
exclude_docs: |
  *.py
hooks:
  - .ci/mkdocs_hooks.py
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [build/api-src]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            show_submodules: false
            members_order: source
            filters: ["!^_"]
            merge_init_into_class: true
