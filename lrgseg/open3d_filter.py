"""The Open3D functions under their first name; they live in :mod:`lrgseg.integrations.open3d`."""

from lrgseg.integrations.open3d import (
    add_instance_attribute,
    colorize_instances,
    from_open3d,
    instance_colors,
    segment_point_cloud,
    to_open3d,
)

__all__ = [
    "add_instance_attribute",
    "colorize_instances",
    "from_open3d",
    "instance_colors",
    "segment_point_cloud",
    "to_open3d",
]
