"""``teleop sweep``: grids of ``teleop run`` / ``teleop ship`` commands over parameters and
seeds, run as Ray tasks (:mod:`teleop.sweep.engine`), from a TOML spec
(:mod:`teleop.sweep.spec`), into one table, a summary over seeds and a figure
(:mod:`teleop.sweep.results`). docs/scaling.md has the design and the costs."""
