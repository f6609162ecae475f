"""Starting a graph: the run plan, the process supervisor, the lifecycle manager, the composed mode."""
