"""What more than one node needs: tasks, the actor and its weight format, the experience batch, goal clouds.

Nothing here imports a node package (``sim_node``, ``learner_node``, the curriculum node) or the DDS
runtime, so each node depends on this layer and never on another node (docs/design.md §7).
"""
