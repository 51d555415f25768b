"""return_objects: the server's segments come back with the grasps, in the grasps' frame."""

from __future__ import annotations

import numpy as np

from graspd.client.sdk import GraspClient
from graspd.core.camera import CameraIntrinsics, depth_to_points

INTRINSICS = CameraIntrinsics(160, 120, 154.0, 154.0, 80.0, 60.0)


def two_boxes() -> tuple[np.ndarray, np.ndarray]:
    """Metric depth of a table 0.6 m away with two boxes on it, and their instance mask."""
    depth = np.full(INTRINSICS.shape, 0.6, dtype=np.float32)
    mask = np.zeros(INTRINSICS.shape, dtype=np.uint8)
    depth[40:80, 30:70], mask[40:80, 30:70] = 0.55, 1
    depth[50:70, 100:120], mask[50:70, 100:120] = 0.57, 2
    return depth, mask


def test_objects_summarise_the_mask_in_the_world_frame_and_name_the_grasps_objects(grasp_server):
    depth, mask = two_boxes()
    T = np.eye(4)
    T[:3, 3] = [0.1, -0.2, 0.9]
    with GraspClient(grasp_server.target) as client:
        detection = client.detect_depth(depth, INTRINSICS, instance_mask=mask, camera_to_world=T,
                                        collision=False, return_objects=True, top_k=200)
        plain = client.detect_depth(depth, INTRINSICS, instance_mask=mask, camera_to_world=T, collision=False,
                                    top_k=200)
    assert plain.objects == ()
    assert [o.id for o in detection.objects] == [1, 2]
    points, pixels = depth_to_points(depth, INTRINSICS)
    labels = mask.reshape(-1)[pixels]
    for segment in detection.objects:
        mine = points[labels == segment.id].astype(np.float64) + T[:3, 3]
        assert segment.num_points == len(mine)
        np.testing.assert_allclose(segment.centroid, mine.mean(axis=0), atol=1e-5)
        np.testing.assert_allclose(segment.min_corner, mine.min(axis=0), atol=1e-5)
        np.testing.assert_allclose(segment.max_corner, mine.max(axis=0), atol=1e-5)
    assert set(detection.grasps.object_ids.astype(int)) <= {0, 1, 2}
    np.testing.assert_array_equal(detection.grasps.array[:, :16], plain.grasps.array[:, :16])


def test_objects_of_a_cloud_come_from_the_servers_own_segmenter(grasp_server):
    from ..live_server import table_scene

    with GraspClient(grasp_server.target) as client:
        detection = client.detect_points(table_scene(), collision=False, return_objects=True)
    assert detection.objects, "the segmenter found no object on the table"
    ids = {o.id for o in detection.objects}
    assert set(detection.grasps.object_ids.astype(int)) - {0} <= ids
    for o in detection.objects:
        assert o.num_points > 0 and (o.min_corner <= o.centroid).all() and (o.centroid <= o.max_corner).all()
    assert sum(o.num_points for o in detection.objects) <= len(table_scene())
