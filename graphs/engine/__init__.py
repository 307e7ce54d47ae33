"""The AND/OR graph engine: model and search, augmented graphs and networks, graph files."""
