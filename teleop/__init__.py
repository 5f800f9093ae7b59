"""Shared core of the teleoperation co-simulation, in layers that import one way (README, "Layers").

kernels  Numba set-up and the numerics both sites share (smooth signs, the FLNN)
config   scenario files, the assembled run, the stability conditions (35)
link     a site's end of the link: the exchange tick, supervision and the Kalman bridge
net      the wire format (msgpack), Zenoh transport and security, certificates, pacing
site     the generic networked site process
recording  Rerun recordings
results  trajectories, metrics, figures, run directories
runners  the in-process runner and the sweep
apps     the programs on top: CLI, launcher, benchmarks, health checks
"""
