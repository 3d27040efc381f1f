"""Pure geometry: rotations, sRT transforms, cameras, boxes and 3D IoU, symmetry (numpy/torch)."""

from monodiff9d.geometry.boxes import (
    IOU_VARIANTS,
    box_corners,
    iou_3d,
    iou_aabb,
    iou_legacy,
    iou_obb,
    symmetric_iou_3d,
    transformed_box_corners,
)
from monodiff9d.geometry.camera import CAMERA25, PRESETS, REAL275, Intrinsics, backproject, backproject_pixels, project
from monodiff9d.geometry.rotations import (
    geodesic_angle,
    matrix_to_rotation_6d,
    project_to_so3,
    random_rotations,
    rotation_6d_to_matrix,
    rotation_about_axis,
    rotation_about_y,
    y_axis_angle,
)
from monodiff9d.geometry.symmetry import CATEGORY_SYMMETRY, Symmetry, is_y_symmetric, y_symmetric_mask
from monodiff9d.geometry.transforms import (
    compose_srt,
    decompose_srt,
    inverse_transform_points,
    size_to_scale_extents,
    transform_points,
)

__all__ = [
    "CAMERA25",
    "CATEGORY_SYMMETRY",
    "IOU_VARIANTS",
    "PRESETS",
    "REAL275",
    "Intrinsics",
    "Symmetry",
    "backproject",
    "backproject_pixels",
    "box_corners",
    "compose_srt",
    "decompose_srt",
    "geodesic_angle",
    "inverse_transform_points",
    "iou_3d",
    "iou_aabb",
    "iou_legacy",
    "iou_obb",
    "is_y_symmetric",
    "matrix_to_rotation_6d",
    "project",
    "project_to_so3",
    "random_rotations",
    "rotation_6d_to_matrix",
    "rotation_about_axis",
    "rotation_about_y",
    "size_to_scale_extents",
    "symmetric_iou_3d",
    "transform_points",
    "transformed_box_corners",
    "y_axis_angle",
    "y_symmetric_mask",
]
