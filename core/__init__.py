"""graspd's core: grasp arrays, the gripper model, the view/angle/depth bins, cameras,
workspaces, plane fits, rigid transforms and file writes that every other package uses.

numpy only, so that the client SDK, the simulator and the network share one definition.
"""
