"""How it learns: windows of the dataset, a jitted data-parallel Adam step, metrics and Orbax checkpoints."""
