"""Host driver: compiled chunks of the engine run to a stop condition (``simulate``,
``simulate_batch``), neighbour lists, cell control, run health. Imports ``core`` only."""
