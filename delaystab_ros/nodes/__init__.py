"""The four nodes of the graph, one per module, each with a ``main()`` for ``ros2 run``."""
