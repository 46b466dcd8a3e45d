# The documentation site: `make docs` (mkdocs build --strict into site/). docs/index.md and
# docs/configuration.md are generated (python -m touchdownd.docsgen; tests/test_docs.py).
site_name: touchdownd
site_description: Autonomous multirotor landing from a gimbal camera, by angles only
docs_dir: docs
site_dir: site
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - toc.follow
    - search.highlight
    - content.code.copy
markdown_extensions:
  - tables
  - toc:
      permalink: true
  - admonition
  - attr_list
  - pymdownx.superfences
  - pymdownx.highlight
validation:
  omitted_files: info
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
nav:
  - Home: index.md
  - Quick start: quickstart.md
  - On a vehicle:
      - Install on a Raspberry Pi: install.md
      - Running on a vehicle: vehicle.md
      - Ground stations: ground-stations.md
      - Configuration reference: configuration.md
      - Safety and signing: safety.md
      - MAVLink signing: signing.md
      - Troubleshooting: troubleshooting.md
  - SITL rehearsal: sitl.md
  - PX4: px4.md
  - DJI (PSDK): psdk.md
  - Marker systems: markers.md
  - Unmarked ground:
      - Overview: unmarked.md
      - The ground map: groundmap.md
      - The classifier's ceiling: classifier.md
  - Benchmarks:
      - Summary: benchmarks.md
      - Fault and fuzz campaign: faults.md
      - Records: records/index.md
  - Internals:
      - Architecture: architecture.md
      - The simulator: simulator.md
      - Layout: layout.md
