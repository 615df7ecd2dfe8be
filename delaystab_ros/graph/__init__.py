"""The graph: run a node graph in-process (runner, sessions) and its experiments."""
