# The documentation site: `mkdocs serve` to read it locally, `mkdocs build --strict` to build it
# into site/ (scripts/test does, and tests/service/test_docs.py checks that it builds without a warning).
site_name: sdm
site_description: Sequential decision making, as a library and a self-hosted decision service.
docs_dir: docs
# The Griffe extension that reads the docstrings (below) is code, not a page.
exclude_docs: |
  _ext/
strict: true

theme:
  name: material
  features:
    - content.code.copy
    - navigation.sections
    - navigation.top
    - navigation.footer
    - search.suggest
    - toc.follow
  palette:
    - media: "(prefers-color-scheme: light)"
      scheme: default
      toggle:
        icon: material/brightness-7
        name: Dark mode
    - media: "(prefers-color-scheme: dark)"
      scheme: slate
      toggle:
        icon: material/brightness-4
        name: Light mode

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.highlight
  - pymdownx.superfences

plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            extensions: [docs/_ext/rst_docstrings.py]
            docstring_options:
              # Parameters documented together ("alpha0, beta0: the prior") are fine.
              warn_unknown_params: false
              warn_missing_types: false
            docstring_style: google
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            heading_level: 2
            members_order: source
            merge_init_into_class: true
            separate_signature: true
            show_signature_annotations: true
            signature_crossrefs: true
            filters: ["!^_"]

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

# One page per topic. A new page goes in the section it belongs to (the library's algorithms,
# the service, operations), and its module's reference under "API reference".
nav:
  - Home: index.md
  - Library:
      - Bandits: bandits.md
      - Simulation: simulation.md
      - Dynamic programming: dynamic-programming.md
      - Q-learning: q-learning.md
      - Policy gradients: policy-gradients.md
      - Value-based and off-policy RL: value-based.md
      - Offline evaluation: offline-evaluation.md
  - Service:
      - HTTP API: api.md
      - Dashboard: dashboard.md
      - Sessions: sessions.md
      - Personalizer: personalizer.md
      - Deployment: deployment.md
      - Load testing: load-testing.md
  - Speed: speed.md
  - Design: design.md
  - API reference:
      - Learners and the registry: reference/learner.md
      - Bandits: reference/bandits.md
      - Q-learning: reference/tabular.md
      - Dynamic programming: reference/dp.md
      - Environments: reference/envs.md
      - Simulation: reference/simulation.md
      - Offline evaluation: reference/ope.md
      - Features: reference/features.md
