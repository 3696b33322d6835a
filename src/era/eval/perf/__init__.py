"""Deployment measurements: decision latency stage by stage (``latency``), the bank at scale
(``scale``), memory and latency over an hour at capacity (``soak``), the simulator's speed
(``world_speed``), and the timing helpers they share (``timing``)."""
