site_name: rtc — real-time chunking
site_description: Real-time chunking for action-chunking flow policies
docs_dir: docs
site_dir: site
strict: true
# the per-level summaries are raw `rtc kinetix report` output beside their CSVs (their figures are
# not committed); results/kinetix.md is the page generated from the same rows
exclude_docs: |
  results/kinetix-*/**/summary-*.md
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
extra_css:
  - stylesheets/extra.css
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.highlight
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: null
            show_source: false
            members_order: source
            show_signature_annotations: true
            separate_signature: true
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Guides:
      - The runtime on a robot: guides/runtime.md
      - Remote inference and batching: guides/remote.md
      - Torch, LeRobot and openpi policies: guides/torch.md
      - Diffusion policies: guides/diffusion.md
      - Training-time RTC: guides/training-time.md
      - "A2C2: a per-step correction": guides/a2c2.md
      - "VLASH: the robot's future state": guides/vlash.md
      - The benchmark and your own task: guides/benchmark.md
      - Kinetix: guides/kinetix.md
      - The wall-clock protocol: guides/wall-clock.md
      - What guidance costs: guides/cost-of-guidance.md
      - "Architecture: layers and where a piece goes": guides/architecture.md
      - The analytic demo: guides/demo.md
      - Past one machine: guides/scale-out.md
  - Results:
      - The fast suite: results/bench.md
      - Kinetix: results/kinetix.md
      - What guidance costs: results/cost.md
      - Serving and the control loop: results/serving.md
      - "Cost model: the paper preset": results/cost-model.md
      - The analytic demo: results/demo.md
      - "The follow-up methods: VLASH, A2C2": results/follow-ups.md
  - Reference:
      - CLI: reference/cli.md
      - API: reference/api.md
      - Changelog: changelog.md
  - Lab notebook:
      - notes/index.md
      - Kinetix findings to 2026-12-17: notes/2026-12-17-kinetix-cpu-findings.md
      - The test suite's time: notes/2026-12-17-test-suite-time.md
      - Numbers moved out of the code: notes/2026-12-18-numbers-from-the-code.md
      - Two test tiers: notes/2026-12-18-test-tiers.md
      - Measurements moved out of the guides: notes/2026-12-18-guide-measurements.md
      - Background runs on a shared machine: notes/2026-12-18-background-runs.md
      - "A2C2: first comparison": notes/2026-12-18-a2c2-first-comparison.md
      - "Training budget and PPO cost": notes/2026-12-18-budget-and-ppo-cost.md
      - "Action bounds and modes": notes/2026-12-18-action-bounds-and-modes.md
      - "Multi-seed PPO across sessions": notes/2026-12-20-multi-seed-ppo-across-sessions.md
      - "A CI run out of time": notes/2026-12-20-ci-timeout.md
      - "hard_lunar_lander, paper protocol": notes/2026-12-20-hll-paper-protocol-sweep.md
      - "hard_lunar_lander, guidance strength": notes/2026-12-20-hll-guidance-strength.md
      - "hard_lunar_lander, policy budget": notes/2026-12-21-hll-policy-budget.md
      - "Paper protocol, two levels": notes/2026-12-21-paper-protocol-two-levels.md
      - "mjc_swimmer, policy budget": notes/2026-12-21-swimmer-policy-budget.md
      - "A fleet under faults": notes/2026-12-21-fleet-faults.md
      - "The cost of a Kinetix step": notes/2026-12-21-kinetix-step-cost.md
      - "The follow-up methods: VLASH, A2C2, BID": notes/2026-12-22-follow-up-methods.md
      - "The last faults of one bad frame": notes/2026-12-23-fleet-last-faults.md
      - "The headline job, method costs": notes/2026-12-23-headline-job-and-method-costs.md
      - "mjc_swimmer at the paper's size": notes/2026-12-23-swimmer-paper-size-first-cells.md
      - "Long chunks and the peer's findings": notes/2026-12-23-long-chunks.md
      - "Exact RTC against the official code": notes/2026-12-24-exact-rtc-against-the-official.md
      - "Both levels at the paper's data size": notes/2026-12-24-both-levels-at-the-papers-size.md
      - "Kinetix batches that shrink": notes/2026-12-24-kinetix-batches-that-shrink.md
