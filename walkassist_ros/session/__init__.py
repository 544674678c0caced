"""Sessions of the walker's node graph: run it (graph, can_graph), record, replay, play, read series, plot.

Above the nodes and the bag storage; docs/nodes.md and docs/bags.md describe the commands.
"""
