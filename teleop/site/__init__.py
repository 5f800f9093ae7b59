"""The generic networked site process (`loop`): the in-process runner's site step, fed by Zenoh."""
