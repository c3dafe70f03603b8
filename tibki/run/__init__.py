"""Running tibki: the fusion loop, its outputs and checkpoints, a planned fusion run, the command line
and the demos."""
