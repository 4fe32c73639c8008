# The documentation site: docs/ as it is on GitHub, plus the API reference (docs/api/) that mkdocstrings renders
# from the package's Google-style docstrings. `make docs` builds it with --strict (warnings are errors), as CI does.
site_name: residual-mppi-gym
site_description: Customize a trained continuous-control policy at execution time with Residual-MPPI (ICLR 2025).
docs_dir: docs
site_dir: site
strict: true
exclude_docs: |
  /hooks/
hooks:
  # Links from docs/ to files beside it (../CHANGELOG.md) work on GitHub but lie outside the site: reported
  # as info while the file exists, a warning (an error under --strict) where it does not.
  - docs/hooks/outside_links.py
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
  not_found: warn

nav:
  - Home: quickstart.md
  - Guides:
      - architecture.md
      - algorithm.md
      - guarantees.md
      - do_no_harm.md
      - dynamics.md
      - tasks.md
      - tuning.md
      - real_time.md
      - goal_conditioned.md
      - imitation.md
      - racing.md
      - rl_baselines.md
      - ecosystem.md
      - benchmarks.md
      - results.md
  - API reference:
      - api/index.md
      - api/planner.md
      - api/wrappers.md
      - api/policy.md
      - api/dynamics.md
      - api/priors.md
      - api/pipelines.md
      - api/tuning.md
      - api/tasks.md
      - api/rewards.md
      - api/types.md
      - api/errors.md
      - api/bundle.md

theme:
  name: mkdocs

markdown_extensions:
  - toc:
      permalink: true

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            # The docstrings' Sphinx spellings (`Example:` sections, reST roles, `::`) read as mkdocstrings renders them.
            extensions:
              - docs/hooks/griffe_docstrings.py:SphinxSpellings
            docstring_style: google
            show_signature: true
            show_signature_annotations: true
            separate_signature: true
            show_root_heading: true
            show_root_full_path: true
            show_source: false
            merge_init_into_class: true
            members_order: source
            filters: ["!^_[^_]"]  # private names hidden; dunders (__call__ of the protocols) shown
            summary: true
