# Static HTML site of docs/: `pip install mkdocs && mkdocs build --strict` (CI does; offline).
# The pages are plain Markdown and read as well on their own.
site_name: gs3lam
site_description: GS3LAM semantic Gaussian-splatting SLAM with a native differentiable rasterizer
docs_dir: docs
site_dir: site
theme: mkdocs
use_directory_urls: false
markdown_extensions:
  - tables
  - fenced_code
  - toc:
      permalink: true
nav:
  - Home: index.md
  - Quick start: quickstart.md
  - Reference:
      - Rasterizer API: api.md
      - Configuration: config.md
  - Tutorials:
      - Your own RGB-D folder: tutorials/own-folder.md
      - The paper's ablations: tutorials/ablations.md
      - rasterize() in your project: tutorials/rasterize.md
      - Reading the outputs: tutorials/outputs.md
  - Troubleshooting: troubleshooting.md
  - Building wheels: building.md
validation:
  links:
    anchors: warn
