"""Scene flow for D-BKI's model where a dataset has none (`tibki fuse … --spatiotemporal --flow estimate`).

`FlowEstimation` holds the settings; `object_points` clusters a scan's moving-class points; `estimate_flow`
gives each point's flow from the rigid motion of its cluster to the next scan (or from the previous one);
`EstimatedFlowReader` gives a reader's scans with that flow, `with_estimated_flow` a list of scans.
"""
from .estimate import FlowEstimation, ObjectPoints, estimate_flow, object_motion, object_points
from .reader import EstimatedFlowReader, with_estimated_flow

__all__ = ["FlowEstimation", "ObjectPoints", "estimate_flow", "object_motion", "object_points",
           "EstimatedFlowReader", "with_estimated_flow"]
