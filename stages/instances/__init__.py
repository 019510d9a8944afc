"""Instances stage: construction layouts -> sequences of task instances (O1', O2', base).

Modules: :mod:`.layouts` (the paper's T_{i,j,k} equations: straight, arc, corner, polyline
walls and ceiling grids), :mod:`.checks` (level, overlap, support), :mod:`.sources` (the brick
pile and the tile station), :mod:`.base` (fixed / every_k / auto base policies),
:mod:`.core` (``build_instances``), :mod:`.params` (``Params`` and the ``[layouts.*]``
schema), :mod:`.io` (MCAP / .rrd writers; the data types and ``read_instances``
are in :mod:`stages.common.activity`), :mod:`.stage` (the shell).

Workspace choices of the bundled layouts (pipeline.toml [layouts.*]; all are parameters):

* The Panda base (``panda_link0``) at the world origin facing +x, bricks on the ground
  (course-1 centres at z = h/2 = 0.0254 m).
* The five paper walls have 7 bricks per course x 3 courses = 21 bricks (the largest count
  the paper reports before a joint-limit failure), 2 mm joints along a course, a half-brick
  stretcher offset (0.0518 m) on even courses. Every pick and place grasp of every brick is
  reachable from the fixed base with every joint >= eps_in = 0.2 rad inside its limits
  (tests/test_instances_reach.py), so a count below 21 measures the planner, not the layout.
  Layout 1 runs along +x at y = 0.45 (x = -0.05 .. 0.57); layout 2 is layout 1 turned by
  -30 degrees (from (0.10, 0.55)); layout 3 runs along +y at x = 0.50 (y = -0.31 .. 0.31);
  layout 4 is a 120-degree arc of radius 0.33 m about (0.20, 0) from -60 to +60 degrees;
  layout 5 is a corner wall: 4 bricks along +x at y = 0.40 from x = 0, then a right turn
  and 3 bricks along -y.
* The pile stands to the robot's right ((0.35, -0.40) for most walls), 2 x 3 bricks per
  layer with finger gaps (0.04 m across, 0.02 m end to end), picked top first.
* The long wall: 36 bricks (12 per course x 3) along y at x = 0.50; with ``every_k`` (k = 3,
  line along y, step 0.3108 m) the base stops at 4 places, going along and back for each
  course, and each stop has its own 9-brick pile fixed relative to the base.
* Ceilings: the frame's flange plane at z = 0.78 .. 0.85 m overhead (the four 1 x 2
  positions of the paper's fixed-base experiment, and a 2 x 2 frame); tiles are picked from
  a station to the robot's right, outside the frame's footprint ((0.25, -0.56, 0.40); two
  rails under the tile's +-x edges, the bottom face free for the vacuum pad; a magazine
  refills it). For the 2 x 2 frame the base moves along y after every tile (between y = 0
  and 0.31) and the station at (0.15, -0.36, 0.42) serves both stops.
"""
