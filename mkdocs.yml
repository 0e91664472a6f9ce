site_name: worldplan
site_description: Planning with an adaptive world model (Thrun, Möller and Linden, NIPS 1990) behind an HTTP endpoint
repo_url: ""
docs_dir: docs
site_dir: site
strict: true
# the site reads from file:// as well as from a server: no fonts or scripts from the network
use_directory_urls: false
theme:
  name: material
  font: false
  features:
    - navigation.sections
    - content.code.copy
hooks:
  - docs/hooks.py
plugins:
  - search
  - offline
  - neoteroi.mkdocsoad:
      use_pymdownx: true
markdown_extensions:
  - tables
  - admonition
  - attr_list
  - md_in_html
  - pymdownx.details
  - pymdownx.superfences
  - toc:
      permalink: true
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
exclude_docs: |
  hooks.py
  data/**/*.md
nav:
  - Home: index.md
  - User guide:
      - Install and first run: guide/first-run.md
      - The planning service: guide/service.md
      - The Python client: guide/client.md
      - Your own simulator: guide/simulators.md
      - Durability and reproducibility: guide/durability.md
      - Ray and PostgreSQL: guide/ray-postgresql.md
      - Tokens, tenants and TLS: guide/security.md
      - Settings: guide/settings.md
  - Reference:
      - Settings reference: reference/settings.md
      - HTTP API: reference/api.md
      - Where the paper is implemented: paper.md
      - Architecture: architecture.md
  - Results:
      - Where the targets stand: results/status.md
      - The suite and cartpole: results/suite.md
      - Pole balancing: results/pole.md
      - Arm and rolling ball: results/arm-ball.md
      - Benchmarks: benchmarks.md
      - Lab notebook: notebook.md
