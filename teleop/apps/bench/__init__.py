"""`make bench`: the speed figures, printed (`python -m teleop.apps.bench`, teleop/apps/bench/__main__.py).
One module per group or small family of groups; table holds the targets and the rows' shared formats,
docs the --docs page's block."""
