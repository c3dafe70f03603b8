"""The map and its inference: BKIMap (a map on Taichi grids), its config, the training set of a scan,
voxel tables, the Taichi start-up, the errors, the host-kernel view and the float64 oracle."""
