"""Parameter studies: a study file names a base scenario, the axes to vary and the metrics to keep;
every point of the product of the axes is one run, run in a Dask task (short runs several to one),
one row of a pyarrow table.

spec.py (the study file, its axes, every run resolved and validated before any starts), tasks.py
(the only Dask user: the cluster, the runs cut into tasks), table.py (the only pyarrow user:
results.parquet, written incrementally), plots.py (the figures and the summary), engine.py (a study
from its file to its outputs), sweep.py (Test C as a study).
"""
