"""The tools around the runtime: the simulated world, evaluation and metrics, the demo, `lef detect`,
BEV pictures, the benchmark and the `lef` command line. An integrator ships `lef_runtime` alone."""
