# Documentation site: `make docs` (mkdocs build --strict --site-dir build/site; warnings are errors).
# Everything needed at build time is local: no social cards, no privacy plugin, no web fonts.
site_name: reciperl
site_description: On-policy policy-gradient reinforcement learning as recipes of named ingredients
# placeholders until the project has a public home (pyproject.toml names no URL yet)
site_url: https://reciperl.github.io/reciperl/
repo_url: https://github.com/reciperl/reciperl
repo_name: reciperl/reciperl
edit_uri: edit/main/docs/
docs_dir: docs
strict: true

theme:
  name: material
  font: false            # system fonts: nothing is fetched from a font service
  palette:
    - scheme: default
      toggle: {icon: material/brightness-7, name: Switch to dark mode}
    - scheme: slate
      toggle: {icon: material/brightness-4, name: Switch to light mode}
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight

# docs/_hooks/ holds build code, not pages (griffe_rst.py: reST markup in docstrings -> Markdown;
# benchmarks.py: BENCHMARKS.md into the Benchmarks page).
exclude_docs: |
  /_hooks/

hooks:
  - docs/_hooks/benchmarks.py

# docs/studies/*.md are sweep outputs (written by `reciperl sweep analyze --out docs/studies`); the
# Experiments page links them, so they are pages without a nav entry of their own.
not_in_nav: |
  /studies/*.md

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.highlight
  - pymdownx.inlinehilite
  - pymdownx.superfences

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            docstring_options:
              # several docstrings document parameters together ("rewards, values, next_values: ...")
              warn_unknown_params: false
              warn_missing_types: false
              # "Returns:" blocks are one description spanning several lines, not one item per line
              returns_multiple_items: false
            show_source: false
            members_order: source
            show_signature_annotations: true
            separate_signature: true
            show_if_no_docstring: true
            merge_init_into_class: true
            filters: ["!^_"]
            show_root_heading: true
            show_root_full_path: true
            heading_level: 2
            extensions:
              - docs/_hooks/griffe_rst.py  # from the repository root (make docs); a !relative tag fails mkdocstrings' pydantic validation

nav:
  - Home: index.md
  - Workflows:
      - Recipes: recipes.md
      - Adding an ingredient: ingredients.md
      - Training and runs: training.md
      - Data-parallel (torchrun): distributed.md
      - Python API: python-api.md
      - Environments: environments.md
      - Imitation: imitation.md
      - Self-play: selfplay.md
      - Information Plane: infoplane.md
      - Experiments: experiments.md
      - Speed: speed.md
      - Benchmarks: benchmarks.md
      - Coming from SB3 / CleanRL: coming-from-sb3-cleanrl.md
      - Development: development.md
      - Changelog: changelog.md
  - API reference:
      - Overview: api/index.md
      - reciperl.api: api/api.md
      - Training loop: api/learn.md
      - Policies: api/policies.md
      - Recipes: api/recipe.md
      - Advantage estimators: api/estimators.md
      - Objectives: api/objectives.md
      - Trust regions: api/trust_region.md
      - Optimisation: api/optim.md
      - Networks: api/nn.md
      - Environments: api/envs.md
      - Drones: api/drones.md
      - Imitation: api/imitation.md
      - Self-play: api/selfplay.md
      - Information Plane: api/analysis.md
      - Evaluation: api/evaluate.md
      - Checkpoints, export and logging: api/io.md
      - Experiments: api/experiments.md
