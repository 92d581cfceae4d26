"""Pure numpy maths shared by the agents and the lock-step simulator (no I/O, clocks or globals).

- ``shapes``: formation offsets f (the paper's V, line, circle, grid, wedge, files)
- ``topology``: adjacency W (the paper's graph, chain, ring, complete, knn, disk, files)
- ``formation``: the formation controller (3)/(12) and the double integrator (1)
- ``avoidance``: the collision-avoidance controller (17) with Pearce's projection term
- ``algorithm1``: Algorithm 1's switching and ``control_step``, the one step everybody runs
- ``limits``: vehicle limits on the commanded velocity
- ``links``: link loss as a pure function of (seed, link, slot), Assumption-1 schedules
- ``stability``: spectrum, the paper's conditions, exact spectral radius, gain design
- ``metrics``: formation error, velocity disagreement, aggregation C(t), separations
- ``geodesy``: global <-> NED about the swarm origin
"""
