"""The lab beside the lerobot-pad plugin: experiments, not the policy.

- `protocol`, `jobs`, `results`, `few_demo`, `paired_difference`: the fair comparison of PAD with
  LeRobot's diffusion policy and ACT (declared configurations, pinned jobs, rows, tables, statistics);
- `cpu_time`, `cpu_speed`, `processes`: training on a CPU-time budget and the unit that makes it comparable
  across machines;
- `recipe`: the CPU recipe (a few methods side by side for one wall clock);
- `cli`: lerobot-pad-benchmark, lerobot-pad-recipe, lerobot-pad-train.

Nothing in `lerobot_pad` imports this package.
"""
