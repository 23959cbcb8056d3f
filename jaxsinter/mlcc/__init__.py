"""MLCC Ni electrodes: the film model, the discontinuity metric, process sweeps and sweep files."""
