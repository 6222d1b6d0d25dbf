"""The top of the chain (lef_runtime <- lef_sim <- lef_model <- lef_export <- lef_tools): the `lef` command
line, the demo, `lef detect`, real-frame evaluation, BEV pictures, the benchmark, the model card and the
studies (diagnose, ablations, turn test). An integrator ships `lef_runtime` alone."""
