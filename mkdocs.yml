site_name: gt-tracking-env
site_description: Multi-robot target tracking among obstacles as a PettingZoo ParallelEnv, with the game-theoretic controllers of Inujima et al. (2014) as baselines
docs_dir: docs
site_dir: site
strict: true
theme:
  name: material
  features:
    - content.code.copy
    - navigation.sections
markdown_extensions:
  - tables
  - admonition
  - toc:
      permalink: true
validation:  # with strict: every one of these fails the build
  nav:
    omitted_files: warn
    not_found: warn
    absolute_links: warn
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn
nav:
  - Home: index.md
  - The model: model.md
  - The environment: environment.md
  - Baselines: baselines.md
  - Batched engine: batched_engine.md
  - Learned policies: learned_policies.md
  - Use with your library: libraries.md
  - On a Ray cluster: cluster.md
  - Large teams: large_teams.md
  - Reproduction report: reproduction.md
  - Headroom (rollout planner): headroom.md
  - Performance and benchmark: performance.md
  - Development: development.md
  - Mutation testing: mutants.md
