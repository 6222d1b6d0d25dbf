"""The base the model, the export and the tools stand on, without torch: the synthetic LiDAR world
(`sim`), its sensors and worlds (`sim_config`), Waymo-style metrics, the evaluation loop over simulated
sequences, parity measures between two runs, loop timing, sweep stacking and progress bars."""
