# The documentation site: `pip install -e '.[docs]'`, then `mkdocs build --strict` (or `mkdocs serve`).
site_name: jgran
site_description: Differentiable, vectorised JAX solver for the traffic equations (model B) of granular convection
docs_dir: docs
site_dir: site
strict: true

theme:
  name: material
  font: false   # the system fonts: no Google Fonts request, the site works offline
  features:
    - navigation.sections
    - navigation.indexes
    - navigation.top
    - navigation.footer
    - content.code.copy
    - search.highlight
  palette:
    - scheme: default
      primary: indigo
      toggle: { icon: material/brightness-7, name: Dark mode }
    - scheme: slate
      primary: indigo
      toggle: { icon: material/brightness-4, name: Light mode }

# Not part of the site: the scripts that made the figures, and this site's build hook.
# (The figures' JSON numbers are published beside the PNGs: the pages link to them.)
exclude_docs: |
  scripts/
  hooks/

hooks:
  - docs/hooks/site_links.py

validation:
  not_found: warn
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn   # a link to a missing #anchor fails the strict build too

markdown_extensions:
  - admonition
  - attr_list
  - md_in_html
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.superfences
  - mdx_truly_sane_lists:  # the docs nest lists by 2 spaces; plain Markdown needs 4 and flattens them
      nested_indent: 2
  - pymdownx.highlight:
      anchor_linenums: true
      pygments_lang_class: true   # a language-* class on each block (the CSS wraps only text blocks)
  - pymdownx.inlinehilite
  - pymdownx.arithmatex:  # $...$ and $$...$$, rendered by the bundled KaTeX (docs/javascripts/katex, offline)
      generic: true

extra_css:
  - stylesheets/extra.css
  - javascripts/katex/katex.min.css

# KaTeX 0.19.1 from the npm registry (MIT, its LICENSE beside it), bundled so that equations render offline
extra_javascript:
  - javascripts/katex/katex.min.js
  - javascripts/katex/auto-render.min.js
  - javascripts/katex-init.js

plugins:
  - search
  # README.md and REPRODUCTION.md live at the repository root: included, with their
  # relative links rewritten to the including page.
  - include-markdown
  - mkdocs-jupyter:
      include: ["*.ipynb"]
      execute: false
      cache: false   # its default cache writes .cache/ into the repository
      # no MathJax from a CDN: the notebooks' $...$ are rendered by the bundled KaTeX (extra_javascript)
      custom_mathjax_url: ""
      include_source: true
      ignore_h1_titles: true
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: numpy
            docstring_section_style: table
            show_source: true
            show_root_heading: true
            show_root_full_path: false
            show_symbol_type_heading: true
            show_symbol_type_toc: true
            show_signature_annotations: true
            separate_signature: true
            signature_crossrefs: false
            members_order: source
            merge_init_into_class: true
            filters: ["!^_"]
            heading_level: 2

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Guides:
      - Run a simulation: run.md
      - Schemes and time steppers: schemes.md
      - Sweeps, bifurcation diagrams and maps: sweep.md
      - Linear stability (section III): stability.md
      - Exact onset (Floquet): floquet.md
      - Branches and bifurcation points: continuation.md
      - Fits of the mean-speed law: fit.md
      - Model B against particles: particles.md
      - Precision and devices: precision.md
      - Reliability: reliability.md
  - The paper:
      - Notes on the paper: paper-notes.md
      - The paper's open questions: regimes.md
      - Reproduction of the paper: reproduction.md
  - Validation:
      - validation/index.md
      - Numerics: validation/numerics.md
      - Stability, Floquet and continuation: validation/stability.md
      - Fits and particles: validation/fit.md
      - The paper's cases: validation/paper.md
  - Notebooks:
      - 1. Fixed bed and bouncing: notebooks/01_fixed_bed_and_bouncing.ipynb
      - 2. Convection rolls: notebooks/02_convection_rolls.ipynb
      - 3. Aspect ratio and laws: notebooks/03_aspect_ratio_and_laws.ipynb
      - 4. Model B against particles: notebooks/04_particles.ipynb
  - API reference:
      - api/index.md
      - Model: api/model.md
      - Solving: api/solving.md
      - Diagnostics: api/diagnostics.md
      - Floquet: api/floquet.md
      - Continuation: api/continuation.md
      - Sweeps: api/sweeps.md
      - Fits: api/fits.md
      - Files: api/files.md
      - Pictures: api/pictures.md
      - Precision and devices: api/precision.md
  - Development:
      - Internals for contributors: api-notes.md
      - Benchmarks: benchmarks.md
      - Changelog: changelog.md
