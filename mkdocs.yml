# The documentation site: pip install -e ".[docs]" && mkdocs build --strict (or mkdocs serve)
site_name: mmjax
site_description: JAX-vectorized Monte Carlo robustness analysis of sliding-mode control with a nonlinear disturbance observer
docs_dir: docs
site_dir: site
strict: true

extra_css:
  - stylesheets/extra.css

theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
    - search.suggest
    - search.highlight

# the repository's address (the header's link to it): set MMJAX_REPO_URL when building the site
repo_url: !ENV MMJAX_REPO_URL

# docs/ also holds the generator of the config reference, the notebooks' runner and the gallery's script: not pages
exclude_docs: |
  /gen_config_reference.py
  /execute_notebooks.py
  /gallery/make_gallery.sh

# writes configs.md (the config reference) from the code at every build
hooks:
  - docs/gen_config_reference.py

plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            show_root_full_path: false
            heading_level: 3
            members_order: source
            merge_init_into_class: true
            separate_signature: true
            show_signature_annotations: false
  # docs/notebooks/*.ipynb: the tutorials of notebooks/ with the outputs of a real run, stored by
  # `python docs/execute_notebooks.py` (tests/test_docs_site.py checks they are fresh): rendered, not run here
  - mkdocs-jupyter:
      include: ["notebooks/*.ipynb"]
      execute: false
      cache: false
      ignore_h1_titles: true  # the nav's titles, not the notebooks' first headings

markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.highlight

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Guide:
      - Configs: guide/configs.md
      - Control laws and observers: guide/laws.md
      - Robots: guide/models.md
      - Monte Carlo: guide/monte-carlo.md
      - Comparisons: guide/compare.md
      - Sweeps: guide/sweeps.md
      - Tuning: guide/tuning.md
      - Worst case: guide/worst-case.md
      - Sensitivity: guide/sensitivity.md
      - Rare failures: guide/rare-events.md
      - Requirements over time (STL): guide/requirements.md
      - The loop as it is built: guide/as-built.md
      - Reports: guide/reports.md
      - Results files and xarray: guide/results-files.md
      - Python API: guide/python-api.md
      - Commands: guide/commands.md
      - Scale and many hosts: guide/scale.md
      - Performance: guide/performance.md
      - float64 or float32: guide/precision.md
  - Config reference: configs.md
  - API reference:
      - Python API: api/mmjax.md
      - Results: api/results.md
      - Config: api/config.md
  - Notebooks:
      - Running the notebooks: guide/notebooks.md
      - 1. The paper's scenario: notebooks/01_paper_reproduction.ipynb
      - 2. Monte Carlo robustness: notebooks/02_monte_carlo_robustness.ipynb
      - 3. A gain sweep: notebooks/03_gain_sweep.ipynb
      - 4. Gradient tuning: notebooks/04_gradient_tuning.ipynb
      - 5. The figure-eight base: notebooks/05_figure_eight_base.ipynb
  - Gallery: gallery.md
